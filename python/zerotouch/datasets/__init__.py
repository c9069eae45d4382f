"""Grasp datasets: LeRobotDataset v3.0 writer/reader and the simulated-episode generator."""

from zerotouch.datasets.lerobot import (
    CODEBASE_VERSION,
    EPISODE_META,
    GraspDataset,
    LeRobotWriter,
    load_lerobot,
    tactile_names,
    write_lerobot,
)

__all__ = ["CODEBASE_VERSION", "EPISODE_META", "GraspDataset", "LeRobotWriter", "load_lerobot", "tactile_names", "write_lerobot"]
