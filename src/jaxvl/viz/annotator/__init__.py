"""The browser task annotator: editing logic (`AnnotatorSession`) and its viser page.

`AnnotatorSession` is plain Python and needs no browser; `run_annotator` starts the
viser server (the `gui` extra: `pip install 'jaxvl[gui]'`), imported only then.
"""

from jaxvl.viz.annotator.session import (
    CARVE_SHAPES,
    SHAPES,
    AnnotatorSession,
    SimReport,
    StageDraft,
    copy_scene,
    default_program,
)


def run_annotator(session=None, *, host: str = "127.0.0.1", port: int = 8080, out_dir=None,
                  block: bool = True):
    """Serve the annotator page for `session` (a new one if None); see
    `jaxvl.viz.annotator.app.AnnotatorApp`. Returns the app (when `block` is False)."""
    from jaxvl.viz.annotator.app import AnnotatorApp

    app = AnnotatorApp(session or AnnotatorSession(), host=host, port=port, out_dir=out_dir)
    if block:
        app.serve_forever()
    return app


__all__ = [
    "CARVE_SHAPES",
    "SHAPES",
    "AnnotatorSession",
    "SimReport",
    "StageDraft",
    "copy_scene",
    "default_program",
    "run_annotator",
]
