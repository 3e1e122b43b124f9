"""Physically based virtual rig: mock capture hardware that traces rays.

See :mod:`drivers.virtual.geometry` for the geometry contract and
:mod:`drivers.virtual.rig` for the entry point.
"""

from drivers.virtual.camera import VirtualCamera
from drivers.virtual.projection import PinholeCamera
from drivers.virtual.realism import PRESETS, CameraModel, MonitorModel, Realism
from drivers.virtual.rig import VirtualRig
from drivers.virtual.scenes import SCENES, Scene, build_scene, scene_names
from drivers.virtual.sensor import RealisticSensor, ToneCurve
from drivers.virtual.transport import LightTransport, build_transport

__all__ = [
    "PRESETS",
    "SCENES",
    "CameraModel",
    "LightTransport",
    "MonitorModel",
    "PinholeCamera",
    "Realism",
    "RealisticSensor",
    "Scene",
    "ToneCurve",
    "VirtualCamera",
    "VirtualRig",
    "build_scene",
    "build_transport",
    "scene_names",
]
