"""Grasp datasets: LeRobotDataset v3.0 writer/reader and the simulated-episode generator."""

from zerotouch.datasets.lerobot import (
    CODEBASE_VERSION,
    GraspDataset,
    LeRobotWriter,
    load_lerobot,
    write_lerobot,
)

__all__ = ["CODEBASE_VERSION", "GraspDataset", "LeRobotWriter", "load_lerobot", "write_lerobot"]
