"""Small geometric converters. Angles in radians unless the name says otherwise."""

import numpy as np


def normal_from_angle(phi: float) -> np.ndarray:
    """Inward unit normal of a planar line with slope angle ``phi``: [sin phi, -cos phi]."""
    return np.array([np.sin(phi), -np.cos(phi)])


def angle_from_normal(n: np.ndarray) -> float:
    """Slope angle phi of a planar line whose inward normal is ``n`` (inverse of the above)."""
    return float(np.arctan2(n[0], -n[1]))


def tangent_from_normal(n: np.ndarray) -> np.ndarray:
    """Planar tangent o = [cos phi, sin phi] for n = [sin phi, -cos phi] (n rotated by +90 deg)."""
    return np.array([-n[1], n[0]])


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vectors (last axis), degrees, in [0, 180]."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    cos = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)
