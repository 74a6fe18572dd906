"""Control allocators (section 4.1): nu_d (T, L, M, N) and lam_hat -> normalised commands u_bar.

    from hexftc.control.allocation import make_allocator, ALLOCATORS
    alloc = make_allocator("newton", vehicle)          # or "paper", "wls", "pinv"
    u_bar = alloc.allocate(nu_d, lam_hat, u_prev=None) # (N,) in [0, 1]
    alloc.nu_achieved(u_bar, lam_hat)                  # (4,) SI, what the command produces

See docs/allocation.md for the measured comparison and the recommended default.
"""

from __future__ import annotations

from hexftc.control.allocation.base import Allocator
from hexftc.control.allocation.common import Problem, attainable_range
from hexftc.control.allocation.newton import NewtonAllocator
from hexftc.control.allocation.paper import PaperAllocator
from hexftc.control.allocation.pinv import PinvAllocator
from hexftc.control.allocation.wls import WlsAllocator
from hexftc.model.vehicle import Vehicle

# name -> class, in the order of hexftc.control.config.AllocatorName (a test checks it)
ALLOCATORS: dict[str, type[Allocator]] = {
    c.name: c for c in (PaperAllocator, NewtonAllocator, WlsAllocator, PinvAllocator)
}


def make_allocator(name: str, vehicle: Vehicle | None = None, options=None, **overrides):
    """A new allocator `name` (one of ALLOCATORS) for `vehicle` (Firefly default), built from
    its options schema object `options` (default: the schema's defaults) with `overrides`
    applied. A bad name or option raises ValueError with one line."""
    try:
        cls = ALLOCATORS[name]
    except KeyError:
        raise ValueError(
            f"allocator name = {name!r} is unknown (known: {', '.join(ALLOCATORS)})"
        ) from None
    return cls(vehicle, options, **overrides)


__all__ = [
    "ALLOCATORS",
    "Allocator",
    "NewtonAllocator",
    "PaperAllocator",
    "PinvAllocator",
    "Problem",
    "WlsAllocator",
    "attainable_range",
    "make_allocator",
]
