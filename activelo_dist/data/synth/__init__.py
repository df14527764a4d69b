"""Synthetic adverse-weather LiDAR pool generator (docs/synth.md).

``build_preset(name, seed, kitti_poses) -> [SequenceSpec]`` lists the sequences of a preset;
``generate_sequence(spec, out_root)`` writes one in KITTI layout and returns its catalog row;
``build_world(spec).scan(frame)`` simulates one scan in memory. The Ray pool job is
``activelo_dist.pipeline.synth_job.generate_pool``.
"""

from activelo_dist.data.synth.generate import (
    SequenceWorld,
    build_world,
    generate_sequence,
    is_sequence_complete,
    read_labels,
    read_synth_meta,
)
from activelo_dist.data.synth.presets import (
    PRESETS,
    SENSORS,
    SceneSpec,
    SensorSpec,
    SequenceSpec,
    TrafficSpec,
    TrajectorySpec,
    WeatherSpec,
    build_preset,
    sequence_seed,
)

__all__ = [
    "PRESETS", "SENSORS", "SceneSpec", "SensorSpec", "SequenceSpec", "SequenceWorld", "TrafficSpec", "TrajectorySpec",
    "WeatherSpec", "build_preset", "build_world", "generate_sequence", "is_sequence_complete", "read_labels",
    "read_synth_meta", "sequence_seed",
]
