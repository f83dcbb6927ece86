"""Stage 6, stacks: an object resting on another object's top is re-based there."""
from __future__ import annotations

import numpy as np

from fallrisk_jax.geom2d import inside_convex, rect_polygon
from fallrisk_jax.perception.geometry import _replace
from fallrisk_jax.scene.spec import Surface


def _stacks(objects, surfaces, p, objects_pts, lab_v, cfg):
    """Object-on-object: an object whose base sits on another object's top (and over it) is re-based there.

    A cluster resting on a support whose lower part (below an upward-facing layer) is wider than its upper
    part is split at that layer into two objects. Here only the re-basing of separate clusters is done; the
    returned surfaces gain the lower object's top face (``on_object=True``, id = its name).
    """
    out = list(objects)
    extra = []
    for i, o in enumerate(objects):
        base = o.center[2] - o.size[2] / 2
        for j, b in enumerate(objects):
            # a ball has no top face to hold things
            if i == j or b.support != o.support or b.shape == "sphere":
                continue
            btop = b.center[2] + b.size[2] / 2
            if abs(base - btop) < cfg.stack_dz and base > b.center[2]:
                poly = rect_polygon(b.center[0], b.center[1], b.size[0], b.size[1], b.yaw)
                if inside_convex(poly, np.array([o.com[:2]]), 0.0).all():
                    out[i] = _replace(o, support=b.name)
                    if not any(s.id == b.name for s in surfaces + extra):
                        extra.append(Surface(b.name, b.name, float(btop), poly, np.zeros(4, bool),
                                             (b.center[0], b.center[1], b.yaw), b.friction, on_object=True))
                    break
    return out, surfaces + extra
