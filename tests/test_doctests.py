"""The examples in the public docstrings run and print what they say."""

from __future__ import annotations

import doctest
import warnings

import pytest

import rtls_eval.detection
import rtls_eval.engine.trajectories


@pytest.mark.parametrize("fn", [rtls_eval.detection.evaluate_detections,
                                rtls_eval.engine.trajectories.compare])
def test_docstring_examples(fn):
    finder = doctest.DocTestFinder()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    tests = finder.find(fn, fn.__name__, globs={})
    assert tests and tests[0].examples
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for t in tests:
            runner.run(t)
    assert runner.failures == 0 and runner.tries > 0
