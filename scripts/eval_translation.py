#!/usr/bin/env python
"""Translate the task set's instructions with the Anthropic API and compare the programs
with the references; see `jaxvl.llm.evaluate` for the report format.

    scripts/eval_translation.py [--tasks-root dataset/tasks] [--out runs/eval_translation.json]
"""

from jaxvl.llm.evaluate import main

if __name__ == "__main__":
    raise SystemExit(main())
