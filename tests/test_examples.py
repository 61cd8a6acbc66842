"""The example notebooks run top to bottom, and are committed without outputs.

Each notebook in examples/ is executed with nbclient in a fresh IPython kernel of the
interpreter running the tests (a kernelspec written to a temporary JUPYTER_PATH, so no
installed kernel is needed), with JAXVL_EXAMPLES_FAST=1 (smaller sizes, as the notebooks
document) and JAXVL_EXAMPLES_OUT pointing at a temporary directory. Any error in any cell
fails the test; a notebook must also show at least one picture.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"
NOTEBOOKS = sorted(EXAMPLES.glob("*.ipynb"))
KERNEL = "jaxvl-examples-test"


def test_the_four_notebooks_are_there():
    names = [p.stem for p in NOTEBOOKS]
    assert names == [
        "01_quickstart",
        "02_simulator_as_jax",
        "03_writing_a_task",
        "04_language_to_program",
    ]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{path.name} cell {i} has outputs"
            assert cell.execution_count is None, f"{path.name} cell {i} has an execution count"
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# ")


@pytest.fixture(scope="module")
def kernel_env(tmp_path_factory):
    """A kernelspec for this interpreter in a temporary JUPYTER_PATH."""
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / KERNEL
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "jaxvl examples (test)",
        "language": "python",
    }))
    return root


def _images(nb) -> int:
    return sum(
        1
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
        if "image/png" in out.get("data", {})
    )


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, kernel_env, tmp_path, monkeypatch):
    if path.stem == "04_language_to_program":
        pytest.importorskip("anthropic")  # the llm extra
    monkeypatch.setenv("JUPYTER_PATH", str(kernel_env))
    monkeypatch.setenv("JAXVL_EXAMPLES_FAST", "1")
    monkeypatch.setenv("JAXVL_EXAMPLES_OUT", str(tmp_path))
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    monkeypatch.delenv("JAXVL_EXAMPLES_LIVE", raising=False)
    monkeypatch.setenv("JAXVL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        kernel_name=KERNEL,
        timeout=300,  # per cell; a cell that hangs fails instead of blocking the suite
        allow_errors=False,
        resources={"metadata": {"path": str(EXAMPLES)}},
    )
    try:
        client.execute()
    except nbclient.exceptions.CellExecutionError as e:
        pytest.fail(f"{path.name} failed:\n{e}")
    assert _images(nb) >= 1, f"{path.name} shows no picture"
    text = "".join(
        out.get("text", "")
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
    )
    assert not re.search(r"Traceback \(most recent call last\)", text)
    # Nothing was written into the repository: results go to JAXVL_EXAMPLES_OUT.
    assert any(tmp_path.iterdir()) or path.stem == "02_simulator_as_jax"


# --- docs/guide.md stays in step with the code ------------------------------------------


def test_guide_lists_every_dsl_function_with_its_signature():
    from jaxvl.dsl import FUNCTIONS

    guide = (REPO / "docs" / "guide.md").read_text()
    missing = [sig for sig, _ in FUNCTIONS.values() if f"`{sig.replace('|', chr(92) + '|')}`"
               not in guide]
    assert missing == []


def test_guide_shows_the_help_of_every_subcommand():
    from jaxvl.cli.main import build_parser

    guide = (REPO / "docs" / "guide.md").read_text()
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    missing = [name for name in sub.choices if f"$ python -m jaxvl {name} --help" not in guide]
    assert sub.choices and missing == []



def test_the_guides_help_texts_are_the_commands_own(monkeypatch):
    """Every `$ python -m jaxvl ... --help` block of the guide is what that command prints
    today (at 80 columns), so a new or changed option cannot leave the guide behind."""
    import argparse
    import re

    from jaxvl.cli.main import build_parser

    monkeypatch.setenv("COLUMNS", "80")
    guide = (REPO / "docs" / "guide.md").read_text()
    blocks = re.findall(r"```\n\$ python -m jaxvl ([^\n]*)--help\n(.*?)\n```", guide, re.DOTALL)
    assert len(blocks) >= 8
    stale = []
    for words, shown in blocks:
        parser = build_parser()
        for w in words.split():
            sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
            parser = sub.choices[w]
        if parser.format_help().rstrip() != shown.rstrip():
            stale.append(words.strip() or "jaxvl")
    assert stale == []
