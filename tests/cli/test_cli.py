"""The ``workbench`` command: subcommands dispatch to the same code as pipelines/*.py."""
from __future__ import annotations

import subprocess
import sys

from workbench import cli


def test_help_lists_every_pipeline(repo_root):
    r = subprocess.run([sys.executable, "-m", "workbench.cli", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    for name in ("stereo", "reconstruct", "animate", "smooth", "benchmark", "demo", "calibrate", "pick-landmarks",
                 "telepresence"):
        assert f"  {name} " in r.stdout
    # one subcommand per pipeline script, and each script is a wrapper of it
    modules = {m for m, _ in cli.COMMANDS.values()}
    scripts = {p.stem for p in (repo_root / "pipelines").glob("*.py")}
    assert modules == scripts
    for s in scripts:
        text = (repo_root / "pipelines" / f"{s}.py").read_text()
        assert f"from workbench.cli.{s} import main" in text and len(text.splitlines()) < 15


def test_subcommand_help_and_unknown():
    r = subprocess.run([sys.executable, "-m", "workbench.cli", "reconstruct", "--help"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and "usage: workbench reconstruct" in r.stdout and "--matcher" in r.stdout
    assert cli.main(["nonsense"]) == 2


def test_no_sys_path_edits(repo_root):
    offenders = [str(p.relative_to(repo_root)) for d in ("workbench", "pipelines", "tests")
                 for p in (repo_root / d).rglob("*.py")
                 if "node_modules" not in p.parts and "sys.path." in p.read_text() and p.name != "test_cli.py"]
    assert offenders == []
