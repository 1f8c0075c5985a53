"""Rendering a batch of parameter values (a sweep, the frames of a time-lapse) across all devices.

`render_batch(scene, {"beta": (B,), "g": (B,)})` renders B images with the named parameters (the names of
`scatter-fit`: `beta`, `g`, `rho`, `absorption`, or scene paths such as `media[1].beta`) set per image. The
batch axis is sharded over a 1-D `jax.sharding.Mesh` of `jax.devices()` (padded to a multiple of the device
count), so the same call uses one CPU, several GPUs, or — after `jax.distributed.initialize()` on each host —
every device of a cluster (`jax.devices()` then lists them all). Under multiple scattering the batch's orders
(static, one for all its images) are chosen for the range of the values given, not the scene's own
(`parameters.structure_for_range`), with a warning where that range needs more than the cap.
"""

from __future__ import annotations

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from scatter_jax.multiple import MAX_RESOLVED_ORDERS
from scatter_jax.pipeline._render import render
from scatter_jax.scene import _parameters as P
from scatter_jax.scene._parse import Scene


def render_batch(scene: Scene, params_batch: dict, devices=None, **render_options) -> jax.Array:
    """Images (B, H, W, 3) for B values of each named parameter (arrays of shape (B,)).

    A coefficient given as a number keeps its colour (the number is its mean over channels), as in fits.
    """
    if not params_batch:
        raise ValueError("render_batch: name at least one parameter")
    names = list(params_batch)
    parameters = P.resolve(scene, names)
    dtype = scene.camera.position.dtype
    columns = [jnp.asarray(params_batch[n], dtype).reshape(-1) for n in names]
    sizes = {c.shape[0] for c in columns}
    if len(sizes) != 1:
        raise ValueError(f"render_batch: the parameters have different batch sizes {sorted(sizes)}")
    values = jnp.stack(columns, axis=1)  # (B, P)
    batch = values.shape[0]
    devices = list(jax.devices() if devices is None else devices)
    padded = -(-batch // len(devices)) * len(devices)
    if padded > batch:  # repeat the last row; its images are dropped below
        values = jnp.concatenate([values, jnp.repeat(values[-1:], padded - batch, axis=0)])
    mesh = Mesh(np.asarray(devices), ("batch",))
    values = jax.device_put(values, NamedSharding(mesh, PartitionSpec("batch")))
    colours = P.colours(scene, parameters)
    base = dataclasses.replace(scene, document=scene.document)
    if P.depends_on_values(base) and not any(isinstance(c, jax.core.Tracer) for c in columns):
        box = [(float(np.min(c)), float(np.max(c))) for c in columns]
        base, capped = P.structure_for_range(base, parameters, box, colours)
        for where, point in capped:
            at = ", ".join(f"{name}={v:g}" for name, v in point.items())
            warnings.warn(f"render_batch: {where} needs more than {MAX_RESOLVED_ORDERS} orders of scattering at "
                          f"{at}; it gets {MAX_RESOLVED_ORDERS}", stacklevel=2)

    def one(row):
        return render(P.set_values(base, parameters, [row[i] for i in range(len(parameters))], colours),
                      **render_options)

    images = jax.jit(jax.vmap(one), out_shardings=NamedSharding(mesh, PartitionSpec("batch")))(values)
    return images[:batch]
