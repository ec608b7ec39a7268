"""Measurement planning: predicted thickness accuracy and the station that reaches it.

:func:`predict` propagates the camera's ToF noise and the board decoder's
position noise through the plate closed form and predicts what the pipeline
keeps (its region test, and the decoder itself run on the model's IR stack,
:mod:`glassgauge.plan.decodability`) (docs/planning.md);
:func:`plan_station` searches board distances and size, pattern bits, fringe
period and frame count for the cheapest station that meets a required RMSE,
and :func:`tile_layout` splits a panel larger than the view into tiles.
"""

from glassgauge.plan.geometry import PlateGeometry, plate_geometry
from glassgauge.plan.model import Prediction, predict, predict_thicknesses
from glassgauge.plan.search import Plan, SearchSpace, TileLayout, plan_station, tile_layout, view_extent_mm
from glassgauge.plan.specs import CAMERAS, CameraModel, ObjectSpec, StationSpec, camera_model

__all__ = [
    "CAMERAS",
    "CameraModel",
    "ObjectSpec",
    "Plan",
    "PlateGeometry",
    "Prediction",
    "SearchSpace",
    "StationSpec",
    "TileLayout",
    "camera_model",
    "plan_station",
    "plate_geometry",
    "predict",
    "predict_thicknesses",
    "tile_layout",
    "view_extent_mm",
]
