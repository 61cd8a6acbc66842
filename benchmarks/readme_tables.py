"""Keep the README's copies of the stored solve tables in step with the stored results.

    python benchmarks/readme_tables.py           # rewrite the marked blocks of the docs
    python benchmarks/readme_tables.py --check   # exit 1 and name each block that is stale

The documents (README.md, with the headline tables, and benchmarks/RESULTS.md, with every
table and its account; `DOCS`) quote parts of `benchmarks/results/solve_table_<tag>.{md,json}`, which
`bench_solve.py --table-only` rebuilds from the stored results. Each quoted part sits
between two HTML comments, invisible on a rendered page:

    <!-- readme_tables: full tasks -->       ... <!-- /readme_tables -->
    <!-- readme_tables: full paired -->      ... <!-- /readme_tables -->
    <!-- readme_tables: full paired-summary -->  ... <!-- /readme_tables -->
    <!-- readme_tables: quick categories -->     ... <!-- /readme_tables -->
    <!-- readme_tables: quick_seeds0-1-2 seeds -->  ... <!-- /readme_tables -->
    <!-- readme_tables: full_60it multi -->      ... <!-- /readme_tables -->
    <!-- readme_tables: full multi -->           ... <!-- /readme_tables -->
    <!-- readme_tables: full_60it_seeds0-1 multi-paired -->  ... <!-- /readme_tables -->
    <!-- readme_tables: full_60it_seeds0-1-2 multi-paired -->  ... <!-- /readme_tables -->

`tasks` is the per-task table (the last table of the .md), keeping the rows where at
least one baseline has a result; `paired` is the ours-against-each-baseline table;
`paired-summary` is the sentence that sums the paired rows up; `categories` is the
table of success rate / mean IoU per category and method (the first of the .md);
`seeds` is every seed's IoU per task and method; `multi` is the multi-stage table of
`solve_multi_<tag>.md` (final IoU per task and method, stages passed), and
`multi-paired` is the same file's ours against each other method over the (task, seed)
draws both have. A block whose table marks a result
(a "- Sample" result of an earlier random-pose draw, †; a multi-stage result without its
stages' final states, ‡) ends with the table's
note on the mark. The text between the
markers is replaced whole, so a figure typed there by hand does not survive; the prose
around them is the writer's. `--check` is what the test suite runs: a result added
without the README regenerated fails it.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from jaxvl import atomic

RESULTS = ROOT / "benchmarks" / "results"
README = ROOT / "README.md"
# the documents that quote stored tables, each synced on its own
DOCS = (README, ROOT / "benchmarks" / "RESULTS.md")
# in bench_solve.SINGLE_ORDER's order
BASELINE_NAMES = {"no-sample": '"- Sample"', "no-sample-tool": '"- Sample" (random tool)',
                  "no-optimize": '"- Optimize"',
                  "cpdeform": "CPDeform"}
WIDTH = 90  # the README's prose wraps here
MARKS = "\u2020\u2021"  # bench_solve's cell marks (OLD_DRAW, NO_STATES), each with a note in the .md
NBSP = "\u00a0"  # keeps '"- Sample"' on one line while wrapping

BLOCK = re.compile(r"(<!-- readme_tables: (?P<tag>\S+) (?P<kind>[\w-]+) -->\n)(?P<body>.*?)"
                   r"(<!-- /readme_tables -->)", re.DOTALL)


class StaleError(Exception):
    pass


def md_tables(md: str) -> list[list[str]]:
    """The Markdown tables of a file, each as its lines, in order."""
    tables, cur = [], []
    for line in md.splitlines():
        if line.startswith("|"):
            cur.append(line)
        elif cur:
            tables.append(cur)
            cur = []
    if cur:
        tables.append(cur)
    return tables


def _table_with_header(tables: list[list[str]], first_cell: str) -> list[str]:
    for t in tables:
        if t[0].startswith(f"| {first_cell} |"):
            return t
    raise StaleError(f"no table whose first column is {first_cell!r}")


def tasks_block(md: str) -> str:
    """The per-task table, rows where no baseline has a result left out."""
    t = _table_with_header(md_tables(md), "task (threshold)")
    head = [c.strip() for c in t[0].strip("|").split("|")]
    try:
        ours = head.index("ours")
    except ValueError:
        raise StaleError("the per-task table has no 'ours' column") from None
    rows = [r for r in t[2:]
            if any(c.strip() != "-" for i, c in enumerate(r.strip("|").split("|"))
                   if i not in (0, ours))]
    return _with_notes(md, t[:2] + rows)


def _with_notes(md: str, table: list[str]) -> str:
    """A table's lines, then the .md's note on each mark the table uses (a paragraph of
    the .md that starts with the mark)."""
    notes = [p for p in md.split("\n\n") if p[:1] in MARKS and p[:1] in "\n".join(table)]
    return "\n".join(table) + "\n" + "".join(f"\n{_wrap(n.strip())}\n" for n in notes)


def _wrap(text: str) -> str:
    """Prose wrapped at the README's width, '"- Sample"' kept whole (a line that began
    with its '- ' would start a Markdown list)."""
    text = text.replace('"- Sample"', f'"-{NBSP}Sample"')
    return textwrap.fill(text, WIDTH, break_on_hyphens=False).replace(NBSP, " ")


def paired_block(md: str) -> str:
    return _with_notes(md, _table_with_header(md_tables(md), "ours against"))


def categories_block(md: str) -> str:
    return _with_notes(md, _table_with_header(md_tables(md), "method"))


def seeds_block(md: str) -> str:
    return _with_notes(md, _table_with_header(md_tables(md), "task | method"))


def multi_block(md: str) -> str:
    return _with_notes(md, _table_with_header(md_tables(md), "task | no action"))


def multi_paired_block(md: str) -> str:
    return _with_notes(md, _table_with_header(md_tables(md), "ours against"))


def summary_block(info: dict) -> str:
    """One sentence over all paired rows, then one clause per baseline."""
    paired = info.get("paired") or {}
    if not paired:
        raise StaleError("the stored table has no paired rows")
    n = sum(len(p["tasks"]) for p in paired.values())
    higher = sum(p["ours_higher"] for p in paired.values())
    ours_ok = sum(p["ours"]["success"] for p in paired.values())
    base_ok = sum(p["baseline"]["success"] for p in paired.values())
    parts = []
    order = [b for b in BASELINE_NAMES if b in paired] + sorted(set(paired) - set(BASELINE_NAMES))
    for b in order:
        p = paired[b]
        k = len(p["tasks"])
        name = BASELINE_NAMES.get(b, b).replace(" ", NBSP)
        parts.append(f"ours {p['ours']['success']} of {k} against "
                     f"{name}'s {p['baseline']['success']} of {k} "
                     f"(mean IoU {p['ours']['iou']:.3f} against {p['baseline']['iou']:.3f})")
    return textwrap.fill(f"**On the tasks each baseline was run on, ours has the higher IoU on {higher} of "
            f"{n} pairs and succeeds on {ours_ok} of {n}; the baselines succeed on "
            f"{base_ok}.** By baseline: " + ", ".join(parts) + ".",
                         WIDTH, break_on_hyphens=False).replace(NBSP, " ") + "\n"


def render(tag: str, kind: str, results: Path = RESULTS) -> str:
    md_path, js_path = results / f"solve_table_{tag}.md", results / f"solve_table_{tag}.json"
    blocks = {"tasks": tasks_block, "paired": paired_block, "categories": categories_block,
              "seeds": seeds_block}
    if kind in ("multi", "multi-paired"):
        md_path = results / f"solve_multi_{tag}.md"
        if not md_path.exists():
            raise StaleError(f"{md_path} does not exist")
        return (multi_block if kind == "multi" else multi_paired_block)(md_path.read_text())
    if kind in blocks:
        if not md_path.exists():
            raise StaleError(f"{md_path} does not exist")
        return blocks[kind](md_path.read_text())
    if kind == "paired-summary":
        if not js_path.exists():
            raise StaleError(f"{js_path} does not exist")
        return summary_block(json.loads(js_path.read_text()))
    raise StaleError(f"unknown block kind {kind!r} (tasks, paired, paired-summary, "
                     f"categories, seeds, multi, multi-paired)")


def sync(text: str, results: Path = RESULTS) -> tuple[str, list[str]]:
    """(the text with every marked block regenerated, a line per block that changed)."""
    changed = []

    def repl(m: re.Match) -> str:
        line = text.count("\n", 0, m.start()) + 1
        try:
            body = render(m["tag"], m["kind"], results)
        except StaleError as e:
            raise StaleError(f"line {line}, block {m['tag']} {m['kind']}: {e}") from None
        if body != m["body"]:
            changed.append(f"line {line}: {m['tag']} {m['kind']}")
        return m.group(1) + body + m.group(5)

    out = BLOCK.sub(repl, text)
    return out, changed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 if stale")
    ap.add_argument("--readme", type=Path, nargs="+", default=list(DOCS), metavar="DOC",
                    help="the documents to sync (default: README.md benchmarks/RESULTS.md)")
    ap.add_argument("--results", type=Path, default=RESULTS,
                    help="where the solve_table_<tag>.{md,json} files are")
    args = ap.parse_args(argv)
    status = 0
    for doc in args.readme:
        status = max(status, _sync_file(doc, args.results, args.check))
    return status


def _sync_file(doc: Path, results: Path, check: bool) -> int:
    text = doc.read_text()
    if not BLOCK.search(text):
        print(f"{doc}: no '<!-- readme_tables: TAG KIND -->' blocks", file=sys.stderr)
        return 1
    try:
        out, changed = sync(text, results)
    except StaleError as e:
        print(f"{doc}: {e}", file=sys.stderr)
        return 1
    if check:
        for c in changed:
            print(f"{doc} {c} differs from the stored results; run "
                  f"python benchmarks/readme_tables.py", file=sys.stderr)
        return 1 if changed else 0
    if changed:
        atomic.write_text(doc, out)
    print("\n".join(f"{doc.name} {c}" for c in changed) or f"{doc.name}: tables already current")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
