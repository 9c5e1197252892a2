"""README's "Python API" block is a doctest: it runs on the bundled sample and checks numbers that could be wrong."""
from __future__ import annotations

import doctest
import os

import pytest


@pytest.mark.slow
def test_readme_python_api(repo_root, monkeypatch):
    monkeypatch.chdir(repo_root)  # the example names samples/sample_capture relative to the checkout
    text = (repo_root / "README.md").read_text()
    assert "## Python API" in text
    parser = doctest.DocTestParser()
    test = parser.get_doctest(text, {}, "README.md", str(repo_root / "README.md"), 0)
    assert len(test.examples) >= 15
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    runner.run(test)
    assert runner.failures == 0, f"{runner.failures} README example(s) failed (run pytest -s to see them)"
    assert os.getcwd() == str(repo_root)
