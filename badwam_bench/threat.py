"""The threat model's fixed numbers and task suites, as plain data: the leaderboard validates a submission against
them without torch or a simulator, and the attacks and environments take their defaults from here."""

from __future__ import annotations

DEFAULT_EPS = 0.03
"""l-inf budget in [0, 1] image units over all views (the paper's 0.06 in [-1, 1] units)."""
QUERY_BUDGET = 16
"""Queries per replan of every query-track attack (spsa, img-pres, square, square-img-pres)."""
MT10: tuple[str, ...] = ("reach-v3", "push-v3", "pick-place-v3", "door-open-v3", "drawer-open-v3", "drawer-close-v3",
                         "button-press-topdown-v3", "peg-insert-side-v3", "window-open-v3", "window-close-v3")
"""Meta-World's MT10 benchmark in its own order (``envs`` checks it against the installed Meta-World)."""
QUICK: tuple[str, ...] = ("reach-v3", "push-v3", "drawer-open-v3", "button-press-topdown-v3", "window-close-v3")
"""A balanced five-task MT10 subset (free-space reaching, pushing, articulated drawer and window, pressing)."""
