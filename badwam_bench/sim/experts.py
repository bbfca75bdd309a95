"""The scripted experts that label the demos: Meta-World's policies, with two documented fixes.

``peg-insert-side-v3``'s stock policy sends the hand back down to the peg whenever the hand is
more than 25 mm above the peg's centre. While the peg is carried that gap sits at 22.7-25.6 mm
(5th-95th percentile over our demos), so about one carrying state in ten is labelled "go down":
the labels flip on a millimetre no camera frame resolves, and a cloned policy dithers. Our
version keeps the stock rule for the grasp and, once the peg is held (gripper closed, peg off the
table), allows a 40 mm gap before it goes back for the peg.

``reach-v3`` scores success on the tool centre point (between the finger pads), 45 mm below the
hand position the observation reports, within 50 mm of the goal; the stock policy drives the
*hand* onto the goal, so the point it settles at is 45 mm off-centre of the success ball and only
about 20 mm of sideways error is tolerated. Our version aims the tool centre point at the goal,
which tolerates 50 mm in every direction. Every other task uses the stock policy.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from metaworld.policies import ENV_POLICY_MAP
from metaworld.policies.policy import Policy
from metaworld.policies.sawyer_peg_insertion_side_v3_policy import (
    SawyerPegInsertionSideV3Policy,
)
from metaworld.policies.sawyer_reach_v3_policy import SawyerReachV3Policy

CARRY_GAP = 0.04
"""Hand-above-peg gap (m) tolerated while the peg is held before the expert regrasps."""
HELD_GRIPPER = 0.6
"""Gripper opening below which (with the peg off the table) the peg counts as held; open is 1.0."""
OFF_TABLE_Z = 0.03
"""Peg-centre height (m) above which it is off the table; it rests at about 0.025."""


class PegInsertSideCarryPolicy(SawyerPegInsertionSideV3Policy):
    """The stock peg-insert-side expert with hysteresis on its "hand level with the peg" test."""

    @staticmethod
    def _desired_pos(o_d: dict[str, npt.NDArray[np.float64]]) -> npt.NDArray[Any]:
        hand, peg = o_d["hand_pos"], o_d["peg_pos"]
        hole = np.array([-0.35, o_d["goal_pos"][1], 0.16])
        held = o_d["gripper_distance_apart"] < HELD_GRIPPER and peg[2] > OFF_TABLE_Z
        if np.linalg.norm(hand[:2] - peg[:2]) > 0.04:
            return peg + np.array([0.0, 0.0, 0.3])
        if abs(hand[2] - peg[2]) > (CARRY_GAP if held else 0.025):
            return peg
        if np.linalg.norm(peg[1:] - hole[1:]) > 0.03:
            return hole + np.array([0.4, 0.0, 0.0])
        return hole


TCP_BELOW_HAND = 0.045
"""How far (m) the tool centre point sits below the observed hand position (constant to 2e-6 m)."""


class ReachToolCentrePolicy(SawyerReachV3Policy):
    """The stock reach expert, aimed with the point that success is measured on."""

    def get_action(self, obs: npt.NDArray[np.float64]) -> npt.NDArray[np.float32]:
        raised = obs.copy()
        raised[-3:] += (0.0, 0.0, TCP_BELOW_HAND)
        return super().get_action(raised)


FIXED_EXPERTS: dict[str, type[Policy]] = {
    "peg-insert-side-v3": PegInsertSideCarryPolicy,
    "reach-v3": ReachToolCentrePolicy,
}


def expert_version(task: str) -> str:
    """Which expert labels ``task``'s demos; stored in the demo cache so a stale cache is refused."""
    return f"{FIXED_EXPERTS[task].__name__}-1" if task in FIXED_EXPERTS else "stock"


def expert_policy(task: str) -> Policy:
    """A fresh expert policy for ``task``."""
    return FIXED_EXPERTS.get(task, ENV_POLICY_MAP[task])()
