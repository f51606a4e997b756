"""scripts/change_size.sh: the size of a run of commits as a submission is measured (diffs, blobs, packed)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "change_size.sh"


def _git(repo: Path, *args: str) -> str:
    environment = {**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
                   "GIT_COMMITTER_EMAIL": "t@t"}
    return subprocess.run(["git", *args], cwd=repo, env=environment, check=True, capture_output=True,
                          text=True).stdout


def _mib(output: str, measure: str) -> float:
    return float(re.search(rf"^{measure}:\s+([0-9.]+) MiB", output, re.MULTILINE).group(1))


@pytest.fixture()
def repo(tmp_path) -> Path:
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    (tmp_path / "scripts").mkdir()
    shutil.copy(SCRIPT, tmp_path / "scripts" / SCRIPT.name)
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", "scripts")
    _git(tmp_path, "commit", "-qm", "base")
    return tmp_path


def test_a_file_added_then_removed_counts_twice(repo):
    (repo / "weights.bin").write_bytes(os.urandom(1 << 20))  # incompressible, like fp16 weights
    _git(repo, "add", "weights.bin")
    _git(repo, "commit", "-qm", "add")
    added = subprocess.run(["bash", "scripts/change_size.sh", "HEAD~1"], cwd=repo, check=True, capture_output=True,
                           text=True).stdout
    _git(repo, "rm", "-q", "weights.bin")
    _git(repo, "commit", "-qm", "remove")
    both = subprocess.run(["bash", "scripts/change_size.sh", "HEAD~2"], cwd=repo, check=True, capture_output=True,
                          text=True).stdout
    assert "commits since HEAD~2: 2" in both
    assert 1.0 <= _mib(added, "blobs") < 1.1 and 2.0 <= _mib(both, "blobs") < 2.1
    # The binary patch of 1 MiB of noise is larger than the file; its removal carries the content again.
    assert _mib(added, "diffs") >= 1.0 and _mib(both, "diffs") >= 2 * _mib(added, "diffs") - 0.1
    assert _mib(both, "packed") < 1.2  # one blob in the pack


def test_an_unknown_base_is_named(repo):
    result = subprocess.run(["bash", "scripts/change_size.sh", "no-such-commit"], cwd=repo, capture_output=True,
                            text=True)
    assert result.returncode == 2 and "no commit no-such-commit" in result.stderr
