"""The spaces a tissue lives in, one module each: ``sphere``, ``flat`` (the bi-periodic box) and
``sheared`` (the flat box under Lees–Edwards boundary conditions).

A space holds its NumPy form (a ``Space`` subclass: ``Sphere``, ``PeriodicBox``) and its compiled
primitives side by side, and registers both (``_base.register``). Kernels call the dispatching
primitives exported here (``disp``, ``normal``, ``put_back``, ...), which resolve to the right
space's while the kernel is compiled; Python code calls the space's methods. Adding a space is
one new module and its import below (docs/architecture.md).
"""

from ._base import (PRIMITIVES, SPACES, Space, disp, drop_normal, normal, normal_dir, normal_turn, put_back,
                    register, release_rigid, remove_rigid, space_named, space_of_kind, tangent_on)
# Registered in this order (the order in which messages list them): the sphere first.
from .sphere import SPHERE, Sphere  # noqa: I001
from .flat import PERIODIC, PeriodicBox
from .sheared import SHEARED, ShearedBox, shear_stress

__all__ = ["PERIODIC", "PRIMITIVES", "SHEARED", "SPACES", "SPHERE", "PeriodicBox", "ShearedBox", "Space", "Sphere",
           "disp", "drop_normal", "normal", "normal_dir", "normal_turn", "put_back", "register", "release_rigid",
           "remove_rigid", "shear_stress", "space_named", "space_of_kind", "tangent_on"]
