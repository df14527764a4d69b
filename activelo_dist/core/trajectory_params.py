"""The parameters of trajectory nodes and edges (``core/trajectory.py``; its module doc explains
each default). Stdlib only, so the config (``config.py``'s ``itss`` and ``data`` sections) takes
its defaults from here without importing the maths."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TrajectoryParams:
    """Node/edge detection and edge-speed parameters (defaults justified in core/trajectory.py)."""

    resample_step_m: float = 1.0
    window_m: float = 20.0
    turn_threshold_deg: float = 30.0
    nms_radius_m: float = 20.0
    stop_gate_m: float = 0.2
    lidar_rate_hz: float = 10.0  # r in Eq. 3

    def __post_init__(self) -> None:
        for name in ("resample_step_m", "window_m", "nms_radius_m", "lidar_rate_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TrajectoryParams.{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.turn_threshold_deg < 180:
            raise ValueError(f"TrajectoryParams.turn_threshold_deg must be in (0, 180), got {self.turn_threshold_deg}")
        if self.stop_gate_m < 0:
            raise ValueError(f"TrajectoryParams.stop_gate_m must be >= 0, got {self.stop_gate_m}")
        if self.window_m < 2 * self.resample_step_m:
            raise ValueError(
                f"TrajectoryParams.window_m ({self.window_m}) must be at least twice resample_step_m "
                f"({self.resample_step_m})"
            )
