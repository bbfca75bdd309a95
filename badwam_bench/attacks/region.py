"""Where an attack may perturb (protocol §4): the whole frame or an additive square patch, on every view or some.

The BadWAM reference code's default attack space is a 32x32 additive patch in the bottom-right
corner; a patch is also the physically realizable attacker (a sticker in the scene). Every attack
multiplies its perturbation by the region's mask, so the frame is untouched outside it and the
eps-ball still bounds it inside.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache

import torch

from badwam_bench.errors import BadInputError

POSITIONS = ("top-left", "top-right", "bottom-left", "bottom-right", "center")
PATCH = re.compile(r"patch:0*([0-9]{1,4})@([a-z-]+|0*[0-9]{1,4}x0*[0-9]{1,4})")
"""ASCII digits only (``\\d`` would take Arabic-Indic ones); leading zeros are read and dropped by ``canonical``."""
VIEWS = re.compile(r"0*[0-9]{1,2}(\+0*[0-9]{1,2})*")
REGION_HELP = "full, or patch:SIZE@POSITION with POSITION one of " + ", ".join(POSITIONS) + " or ROWxCOL (its top-left pixel, e.g. 10x20)"
VIEWS_HELP = "all, or view indices joined by + such as 0 or 0+1"
"""Not commas: a comma separates the values of a sweep on the command line."""


@dataclass(frozen=True)
class Region:
    """An attack's region: ``region`` ``full`` or ``patch:SIZE@POSITION``, on ``views`` ``all`` or some view indices."""

    region: str = "full"
    views: str = "all"

    def __post_init__(self) -> None:
        if isinstance(self.views, int) and not isinstance(self.views, bool):  # ``views=1`` on the command line is an int
            object.__setattr__(self, "views", str(self.views))
        if not isinstance(self.region, str) or (self.region != "full" and not PATCH.fullmatch(self.region)):
            raise BadInputError(f"unknown attack region {self.region!r}; valid: {REGION_HELP}")
        match = PATCH.fullmatch(self.region)
        if match and not match.group(2)[0].isdigit() and match.group(2) not in POSITIONS:
            raise BadInputError(f"unknown patch position {match.group(2)!r} in region {self.region!r}; valid: {REGION_HELP}")
        if match and int(match.group(1)) < 1:
            raise BadInputError(f"patch size must be >= 1 pixel, got region {self.region!r}")
        if not isinstance(self.views, str) or (self.views != "all" and not VIEWS.fullmatch(self.views)):
            raise BadInputError(f"unknown attack views {self.views!r}; valid: {VIEWS_HELP}")
        listed = [int(v) for v in self.views.split("+")] if self.views != "all" else []
        if listed != sorted(set(listed)):  # one spelling per view set, so one store key
            once = "+".join(map(str, sorted(set(listed))))
            raise BadInputError(f"attack views {self.views!r} must name each view once, in increasing order: {once!r}")
        object.__setattr__(self, "region", canonical(self.region))  # one spelling, so one store key: 0032 is 32
        if listed:
            object.__setattr__(self, "views", "+".join(map(str, listed)))

    @property
    def default(self) -> bool:
        return self.region == "full" and self.views == "all"

    def params(self) -> dict[str, str]:
        """Only what differs from the whole frame on every view, so default runs keep their store keys."""
        return {**({"region": self.region} if self.region != "full" else {}),
                **({"views": self.views} if self.views != "all" else {})}

    def view_indices(self, n_views: int) -> list[int]:
        """The attacked views of a frame with ``n_views`` views; an index beyond them is a one-line error."""
        if self.views == "all":
            return list(range(n_views))
        chosen = sorted({int(v) for v in self.views.split("+")})
        if chosen[-1] >= n_views:
            raise BadInputError(f"attack views {self.views!r} name view {chosen[-1]}, but frames have {n_views} "
                                f"(valid: 0..{n_views - 1})")
        return chosen

    def box(self, h: int, w: int) -> tuple[int, int, int, int]:
        """(top, left, height, width) of the region in an ``h`` x ``w`` view; a patch that does not fit is refused."""
        match = PATCH.fullmatch(self.region)
        if match is None:
            return 0, 0, h, w
        size, where = int(match.group(1)), match.group(2)
        if size > min(h, w):
            raise BadInputError(f"patch size {size} does not fit {h}x{w} views (valid: 1..{min(h, w)})")
        if where[0].isdigit():
            top, left = (int(x) for x in where.split("x"))
            if top + size > h or left + size > w:
                raise BadInputError(f"patch {self.region!r} runs past the {h}x{w} view (its top-left pixel must be "
                                    f"within 0..{h - size}x0..{w - size})")
            return top, left, size, size
        top = {"top": 0, "bottom": h - size, "center": (h - size) // 2}[where.split("-")[0]]
        left = {"left": 0, "right": w - size, "center": (w - size) // 2}[where.split("-")[-1]]
        return top, left, size, size

    def check_fits(self, n_views: int, h: int, w: int) -> None:
        """Refuse, before any episode, a region these frames cannot hold."""
        self.view_indices(n_views)
        self.box(h, w)

    def mask(self, shape: tuple[int, ...]) -> torch.Tensor:
        """1 inside the region and 0 outside, shaped ``[V, 1, h, w]`` to broadcast over a ``[B, V, C, h, w]`` delta."""
        return _mask(self, *shape[-4:-3], *shape[-2:])

    def confine(self, delta: torch.Tensor) -> torch.Tensor:
        """``delta`` with everything outside the region set to zero (unchanged for the whole frame); a selection, not a
        product, so a non-finite value outside cannot leak through as NaN."""
        if self.default:
            return delta
        return torch.where(self.mask(tuple(delta.shape)) > 0, delta, torch.zeros((), dtype=delta.dtype))


def canonical(region: str) -> str:
    """A valid region's one spelling: each number in canonical integer text (``patch:0032@01x2`` is ``patch:32@1x2``)."""
    match = PATCH.fullmatch(region)
    if match is None:
        return region
    where = match.group(2)
    if where[0].isdigit():
        where = "x".join(str(int(x)) for x in where.split("x"))
    return f"patch:{int(match.group(1))}@{where}"


@cache
def _mask(region: Region, n_views: int, h: int, w: int) -> torch.Tensor:
    top, left, height, width = region.box(h, w)
    with torch.inference_mode(False):  # cached: first built under inference mode, later used where gradients flow
        mask = torch.zeros(n_views, 1, h, w)
        for v in region.view_indices(n_views):
            mask[v, :, top:top + height, left:left + width] = 1.0
    return mask
