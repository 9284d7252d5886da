"""Digital twins of an RTLS: fitted error processes that look like recordings.

:class:`~rtls_eval.twin.model.TwinModel` fits, from one evaluated configuration, the
magnitude model, the direction and spatial bias, the temporal dependence and the
availability; it simulates what the system would report for any ground-truth track.
:mod:`rtls_eval.twin.document` reads and writes twin JSON, :mod:`rtls_eval.twin.scene`
writes simulated campaigns and MQTT captures, :mod:`rtls_eval.twin.validate` checks a twin
against its recording.
"""
