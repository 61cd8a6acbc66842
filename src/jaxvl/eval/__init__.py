"""Metrics and report tables."""

from jaxvl.eval.metrics import StageMetrics, count_pieces, scene_iou, stage_metrics

__all__ = ["StageMetrics", "count_pieces", "scene_iou", "stage_metrics"]
