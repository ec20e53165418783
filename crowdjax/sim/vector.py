"""Planar vectors as pairs of arrays (structure of arrays), with RVO2's ``Vector2`` arithmetic.

``Vec(x, y)``: the two components as separate arrays of any (equal) shape, so that a batch of
vectors is two contiguous arrays rather than one array with a trailing axis of 2 (XLA then
fuses each component's arithmetic without recomputing the other's). The operations are RVO2's,
operand for operand: ``v * s`` and ``s * v`` componentwise products, ``v / s`` a product with
the reciprocal ``1 / s`` (here finite at ``s = 0``), ``dot``, ``det``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Vec(NamedTuple):
    x: jax.Array
    y: jax.Array

    def __add__(self, other: Vec) -> Vec:  # type: ignore[override]
        return Vec(self.x + other.x, self.y + other.y)

    def __sub__(self, other: Vec) -> Vec:
        return Vec(self.x - other.x, self.y - other.y)

    def __neg__(self) -> Vec:
        return Vec(-self.x, -self.y)

    def __mul__(self, scalar) -> Vec:  # type: ignore[override]
        return Vec(self.x * scalar, self.y * scalar)

    def __rmul__(self, scalar) -> Vec:  # type: ignore[override]
        return Vec(scalar * self.x, scalar * self.y)

    def __truediv__(self, scalar) -> Vec:
        inverse = 1.0 / jnp.where(scalar != 0, scalar, 1.0)
        return Vec(self.x * inverse, self.y * inverse)



def vec(array: jax.Array) -> Vec:
    """``(..., 2)`` -> ``Vec``."""
    return Vec(array[..., 0], array[..., 1])


def array(vector: Vec) -> jax.Array:
    """``Vec`` -> ``(..., 2)``."""
    return jnp.stack([vector.x, vector.y], axis=-1)


def take(vector: Vec, index) -> Vec:
    """``vector[index]`` of both components."""
    return Vec(vector.x[index], vector.y[index])


def dot(a: Vec, b: Vec) -> jax.Array:
    return a.x * b.x + a.y * b.y


def det(a: Vec, b: Vec) -> jax.Array:
    return a.x * b.y - a.y * b.x


def where(condition: jax.Array, a: Vec, b: Vec) -> Vec:
    return Vec(jnp.where(condition, a.x, b.x), jnp.where(condition, a.y, b.y))


def normalize(vector: Vec) -> Vec:
    return vector / jnp.sqrt(dot(vector, vector))


def perpendicular(vector: Vec) -> Vec:
    """``(-y, x)``: the left normal."""
    return Vec(-vector.y, vector.x)
