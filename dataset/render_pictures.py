"""Render every task's key-frame strip to dataset/pictures/NAME.png and list them in
dataset/README.md (between the 'pictures' markers, rewritten on every run).

    python dataset/render_pictures.py
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))

from jaxvl.tasks import list_tasks
from jaxvl.viz import render_task

BEGIN, END = "<!-- pictures: begin -->", "<!-- pictures: end -->"


def main() -> int:
    out = HERE / "pictures"
    out.mkdir(exist_ok=True)
    lines = [BEGIN, "", "## Key frames", ""]
    for d in list_tasks(HERE / "tasks"):
        p = render_task(d, out / f"{d.name}.png")
        lines += [f"**{d.name}**", "", f"![{d.name}](pictures/{p.name})", ""]
        print(p)
    lines.append(END)
    readme = HERE / "README.md"
    text = readme.read_text()
    if BEGIN in text:
        text = text[: text.index(BEGIN)].rstrip() + "\n"
    readme.write_text(text + "\n" + "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
