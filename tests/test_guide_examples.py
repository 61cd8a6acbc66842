"""Every Python block of docs/guide.md runs as written, as the guide says it does: from the
repository root, on the CPU, each block on its own (a fresh namespace; one interpreter for
all of them, so JAX is imported once)."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

RUNNER = r"""
import json, runpy, sys, traceback
failed = []
for i, path in enumerate(sys.argv[1:]):
    try:
        runpy.run_path(path, run_name="__main__")
    except BaseException:
        failed.append((i, traceback.format_exc(limit=-3)))
print("@@" + json.dumps(failed))
"""


@pytest.mark.slow
def test_every_python_block_of_the_guide_runs(tmp_path):
    blocks = re.findall(r"```python\n(.*?)\n```", (REPO / "docs" / "guide.md").read_text(),
                        re.DOTALL)
    assert len(blocks) >= 10  # the guide has one per subpackage at least
    files = []
    for i, code in enumerate(blocks):
        f = tmp_path / f"guide_block_{i:02d}.py"
        f.write_text(code + "\n")
        files.append(str(f))
    # the parts of the checkout a block could write into (benchmark runs write elsewhere)
    status = ["git", "status", "--porcelain", "--untracked-files=all", "--", "dataset", "docs",
              "src", "grammar", "examples", "tests"]
    before = subprocess.run(status, cwd=REPO, capture_output=True, text=True,
                            check=False).stdout
    run = subprocess.run([sys.executable, "-c", RUNNER, *files], cwd=REPO, capture_output=True,
                         text=True, check=False, timeout=900,
                         env={**os.environ, "JAX_PLATFORMS": "cpu", "MPLBACKEND": "Agg"})
    assert run.returncode == 0, run.stderr[-3000:]
    failed = json.loads(run.stdout.rsplit("@@", 1)[1])
    report = "\n\n".join(f"block {i} ({blocks[i].splitlines()[0]!r}):\n{tb}" for i, tb in failed)
    assert failed == [], report
    # and the blocks leave the checkout as they found it (what they write goes elsewhere)
    after = subprocess.run(status, cwd=REPO, capture_output=True, text=True,
                           check=False).stdout
    assert after == before
