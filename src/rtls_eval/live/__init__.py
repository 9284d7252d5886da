"""Run-time parts that talk to an MQTT broker: record and replay (:mod:`~rtls_eval.live.mqtt`),
and the safety monitor (:mod:`~rtls_eval.live.monitor`, around the pure
:class:`~rtls_eval.live.monitor.SafetyEngine`)."""
