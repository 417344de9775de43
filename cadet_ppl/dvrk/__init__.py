"""cadet_ppl.dvrk — the da Vinci Research Kit adapter (§VIII of the paper).

A ROS-free robot link speaking the dVRK sawSocketStreamer UDP/JSON protocol
(CRTK names, SI units), a backend-independent safety layer, a protocol-faithful
fake streamer that can drive a simulated scene, feature sources (sim2d, video
with OpenCV Lucas–Kanade, a plug-in point for learned trackers), and
:class:`DvrkPlant`, which satisfies :class:`cadet_ppl.plant.Plant`.

Layers, outermost first::

    controller (mm, camera frame)
      └─ DvrkPlant            mm ↔ m, features, hold after k lost frames
           ├─ FeatureSource   frames → proxy/target points (mm, camera frame, NaN = lost)
           └─ SafetyLayer     state/freshness checks, clamp, workspace, hand-eye, spreading
                └─ CrtkBackend  SocketStreamerBackend (UDP/JSON) | CrtkRosBackend (ROS)
                     └─ the dVRK's sawSocketStreamer | FakeSocketStreamer (+ SceneLink)

Names are imported lazily (no OpenCV or socket setup on ``import``).
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "CartesianPose": "cadet_ppl.dvrk.backend",
    "OperatingState": "cadet_ppl.dvrk.backend",
    "CrtkBackend": "cadet_ppl.dvrk.backend",
    "SocketStreamerBackend": "cadet_ppl.dvrk.socket_streamer",
    "CrtkRosBackend": "cadet_ppl.dvrk.ros_backend",
    "DatagramError": "cadet_ppl.dvrk.wire",
    "SafetyLayer": "cadet_ppl.dvrk.safety",
    "HandEye": "cadet_ppl.dvrk.safety",
    "Fault": "cadet_ppl.dvrk.safety",
    "FakeSocketStreamer": "cadet_ppl.dvrk.fake",
    "NetworkConditions": "cadet_ppl.dvrk.fake",
    "SceneLink": "cadet_ppl.dvrk.fake",
    "FeatureFrame": "cadet_ppl.dvrk.features",
    "FeatureSource": "cadet_ppl.dvrk.features",
    "Sim2dFeatureSource": "cadet_ppl.dvrk.features",
    "VideoFeatureSource": "cadet_ppl.dvrk.features",
    "LucasKanadeTracker": "cadet_ppl.dvrk.features",
    "PointTracker": "cadet_ppl.dvrk.features",
    "Segmenter": "cadet_ppl.dvrk.features",
    "RegionSegmenter": "cadet_ppl.dvrk.features",
    "PixelCalibration": "cadet_ppl.dvrk.features",
    "DvrkPlant": "cadet_ppl.dvrk.plant",
    "DvrkSession": "cadet_ppl.dvrk.plant",
    "open_dvrk_session": "cadet_ppl.dvrk.plant",
    "DvrkConfig": "cadet_ppl.dvrk.config",
    "SafetyConfig": "cadet_ppl.dvrk.config",
    "StreamerConfig": "cadet_ppl.dvrk.config",
    "HandEyeConfig": "cadet_ppl.dvrk.config",
    "FeatureConfig": "cadet_ppl.dvrk.config",
    "FakeConfig": "cadet_ppl.dvrk.config",
    "load_dvrk_config": "cadet_ppl.dvrk.config",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'cadet_ppl.dvrk' has no attribute {name!r}")
