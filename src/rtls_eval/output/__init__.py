"""Outputs of an evaluation: results.json / models.json / errors files
(:mod:`~rtls_eval.output.writers`), the paper's tables (:mod:`~rtls_eval.output.tables`),
figures (:mod:`~rtls_eval.output.plotting`), the HTML report (:mod:`~rtls_eval.output.report`)
and capture conversion (:mod:`~rtls_eval.output.convert`). They read the
:class:`rtls_eval.results.ErrorData` protocol, never an engine's own types."""
