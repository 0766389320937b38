"""Shared fixtures: coarse grids and solved tubes, cached for the whole session."""

import functools
from pathlib import Path

import pytest

import reachsafe as rs

rs.configure()  # 64-bit mode and the compilation cache, before any test module makes an array
from reachsafe.cases import quadrotor as q  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
COARSE_GRID = ROOT / "grids" / "quadrotor_vertical_coarse.toml"


@functools.cache
def resolver(k: float, shape: int = 61) -> rs.Resolver:
    grid = rs.GridSpec(lo=(0.0, -5.0), hi=(3.0, 6.0), shape=(shape, shape), names=("z", "v_z"))
    return rs.Resolver(q.VerticalQuadrotor(k=k), grid, q.quadrotor_spec(), q.HORIZON, (q.X0_LO, q.X0_HI))


@functools.cache
def problem(k_model: float, feedback: bool = True) -> rs.Problem:
    return q.quadrotor_problem(q.VerticalQuadrotor(k=k_model), resolver(k_model), feedback)


@pytest.fixture(scope="session")
def coarse_grid_file():
    return COARSE_GRID
