"""PONNET's inverse as stage 3's inverse model: joints clamped to the limits and refined through the forward model.

:class:`PonnetInverseModel` turns target marker features into joint angles: the inverse (coupled, or per limb
with the arms decoupled), clamped to the joint limits, then refined by gradient steps through PONNET forward
(size errors weighed down, limbs kept near poses where stage 2 saw the hands, away from poses where stage 2's
visibility model expects a hand to be hidden and, after a rehearsal, away from poses where a hand was lost). Why:
docs/design.md, "Stage 3: imitation".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from bhr_imitation.arms import ArmAssignment, copy_frozen
from bhr_imitation.features import COLOURS, FEATURES, ImitationError

__all__ = [
    "AVOID_RADIUS",
    "AVOID_WEIGHT",
    "HIDDEN_LOGIT",
    "HIDDEN_WEIGHT",
    "SEEN_RADIUS",
    "SEEN_WEIGHT",
    "SIZE_WEIGHT",
    "PonnetInverseModel",
]


#: Weight of the size errors against x and y in the inverse's refinement (docs/design.md, "Stage 3: imitation").
SIZE_WEIGHT = 0.1
#: The refinement keeps each limb within this distance (a fraction of the joints' ranges, Euclidean over the
#: limb's joints) of a pose where stage 2 saw the hands, with this weight (docs/design.md, "Stage 3: imitation").
SEEN_RADIUS = 0.05
SEEN_WEIGHT = 10.0
#: After a rehearsal, the refinement keeps each limb this far (same units) from poses where its hand was lost,
#: with this weight (:mod:`bhr_imitation.rehearsal`).
AVOID_RADIUS = 0.15
AVOID_WEIGHT = 100.0
#: With ``hidden_weight > 0`` the refinement pays ``hidden_weight * max(0, logit P(hidden) - HIDDEN_LOGIT)**2`` per
#: step and hand from the first pass on, P(hidden) from stage 2's visibility model
#: (:mod:`bhr_learning.stage2.visibility`); a pose the model calls hidden (P > 0.5) is one whose logit is above
#: HIDDEN_LOGIT = 0. Off by default: on seeds 0-4 weights 1 and 10 lost as many marker steps as 0 (the plans lie
#: away from the quick exploration's poses, where the model knows nothing; docs/findings.md, the visibility model).
HIDDEN_LOGIT = 0.0
HIDDEN_WEIGHT = 0.0


class PonnetInverseModel:
    """PONNET's inverse as an :class:`~bhr_imitation.retarget.InverseModel`: joints clamped to limits, refined.

    Parameters
    ----------
    inverse : bhr_learning.stage2.ponnet.Ponnet
        Marker features (:data:`FEATURES`, any column order) -> joint angles.
    lower, upper : (J,) arrays
        Joint limits in the inverse's output order (rad).
    forward : bhr_learning.stage2.ponnet.Ponnet, optional
        Joint angles -> features; needed when ``refine_steps > 0``.
    refine_steps : int
        Adam steps through the forward model (docs/design.md, "Stage 3: imitation"); 0 = the plain inverse, clamped.
    smoothness : float
        Weight of the step-to-step joint change (in units of each joint's range) against the feature error
        (z-scored by the forward model's statistics).
    size_weight : float
        Weight of each hand's size error against its x and y errors (1 = all three alike in z-scored units).
    seen : (N, J) array, optional
        Joint angles (inverse output order) of poses where stage 2 saw both hands; with ``seen_weight > 0`` the
        refinement pays ``seen_weight * max(0, d - seen_radius)**2`` per step and limb, ``d`` the limb's
        distance (in fractions of its joints' ranges) to the nearest seen pose.
    seen_radius, seen_weight : float
        See ``seen``.
    visibility : mapping, optional
        Colour -> :class:`~bhr_learning.stage2.visibility.HandVisibility` over joints of the inverse's output;
        with ``hidden_weight > 0`` the refinement pays ``hidden_weight * max(0, logit P(hidden) - HIDDEN_LOGIT)**2``
        per step and hand. None = no visibility term.
    hidden_weight : float
        See ``visibility``.

    Attributes
    ----------
    avoid : dict, optional
        Colour -> (N, J) joint angles where that hand was lost (a rehearsal,
        :func:`~bhr_imitation.rehearsal.lost_poses`); the refinement then pays
        ``AVOID_WEIGHT * max(0, AVOID_RADIUS - d)**2`` per step for the limb that drives it, ``d`` its distance to
        the nearest such pose. None (default) = nothing to avoid.
    seed : int
        Seeds torch inside the refinement (Adam itself is deterministic; kept for bit-for-bit repeats).
    arms : ArmAssignment, optional
        Decouple the arms (:mod:`bhr_imitation.arms`): each hand's target features set only the joints of the
        limb that drives it, through the inverse with the other hand's features at their explored mean and a
        refinement against that hand's features alone; every other joint is held at its explored mean (the
        inverse's training mean of the joints). None = the study's coupled inverse (all 6 features -> all
        joints).
    """

    def __init__(
        self,
        inverse: Any,
        lower: np.ndarray,
        upper: np.ndarray,
        *,
        forward: Any = None,
        refine_steps: int = 200,
        smoothness: float = 0.1,
        seed: int = 0,
        arms: ArmAssignment | None = None,
        size_weight: float = SIZE_WEIGHT,
        seen: np.ndarray | None = None,
        seen_radius: float = SEEN_RADIUS,
        seen_weight: float = SEEN_WEIGHT,
        visibility: Mapping[str, Any] | None = None,
        hidden_weight: float = HIDDEN_WEIGHT,
    ) -> None:
        if sorted(inverse.input_names) != sorted(FEATURES):
            raise ImitationError(f"the PONNET inverse takes {list(inverse.input_names)}, expected {list(FEATURES)}")
        self.inverse = inverse
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        if self.lower.shape != (len(inverse.output_names),) or not np.all(self.lower < self.upper):
            raise ImitationError(
                f"need one lower < upper limit per joint of the inverse ({len(inverse.output_names)}), "
                f"got {self.lower.tolist()} and {self.upper.tolist()}"
            )
        if refine_steps < 0:
            raise ValueError(f"refine_steps must be >= 0, got {refine_steps}")
        if not (math.isfinite(size_weight) and size_weight >= 0):
            raise ValueError(f"size_weight must be a number >= 0, got {size_weight}")
        self.size_weight = float(size_weight)
        if not (math.isfinite(seen_radius) and seen_radius >= 0 and math.isfinite(seen_weight) and seen_weight >= 0):
            raise ValueError(f"seen_radius and seen_weight must be numbers >= 0, got {seen_radius}, {seen_weight}")
        if seen is not None:
            seen = np.asarray(seen, dtype=np.float64)
            if seen.ndim != 2 or seen.shape[1] != len(inverse.output_names) or not len(seen):
                raise ImitationError(
                    f"seen poses: expected (N, {len(inverse.output_names)}) joint angles, got shape {seen.shape}"
                )
        self.seen = seen
        self.seen_radius, self.seen_weight = float(seen_radius), float(seen_weight)
        if not (math.isfinite(hidden_weight) and hidden_weight >= 0):
            raise ValueError(f"hidden_weight must be a number >= 0, got {hidden_weight}")
        for colour, hand in (visibility or {}).items():
            missing = [j for j in hand.joints if j not in inverse.output_names]
            if colour not in COLOURS or missing:
                raise ImitationError(
                    f"visibility model of the {colour} hand: joints {missing} are not the inverse's "
                    f"{list(inverse.output_names)}, or {colour} is not one of {', '.join(COLOURS)}"
                )
        self.visibility = dict(visibility or {})
        self.hidden_weight = float(hidden_weight)
        self.avoid: dict[str, np.ndarray] | None = None
        if refine_steps and forward is None:
            raise ImitationError("refining the inverse needs PONNET's forward model (ponnet_forward.*)")
        if forward is not None and (
            list(forward.input_names) != list(inverse.output_names) or sorted(forward.output_names) != sorted(FEATURES)
        ):
            raise ImitationError(
                f"PONNET's forward model maps {list(forward.input_names)} -> {list(forward.output_names)}, which does "
                f"not match the inverse {list(inverse.input_names)} -> {list(inverse.output_names)}"
            )
        self.forward = forward
        self.refine_steps = int(refine_steps)
        self.smoothness = float(smoothness)
        self.seed = int(seed)
        self._in_order = [FEATURES.index(n) for n in inverse.input_names]
        names = list(inverse.output_names)
        if arms is not None:
            unknown = [n for c in COLOURS for n in arms.joints_of(c) if n not in names]
            if unknown:
                raise ImitationError(f"arm joint(s) {unknown} are not joints of the PONNET inverse {names}")
        self.arms = arms
        #: Per colour, which joints (inverse output order) its limb owns.
        self._own = {c: np.array([n in arms.joints_of(c) for n in names]) for c in COLOURS} if arms else {}
        #: Held joint values (the explored mean) for joints no hand drives.
        self._hold = np.clip(np.asarray(inverse.output_mean, dtype=np.float64), self.lower, self.upper)
        #: Joint values the last :meth:`joint_angles` call clamped to the limits (before refinement).
        self.last_clamped = 0

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.inverse.output_names)

    def joint_angles(self, targets: np.ndarray) -> np.ndarray:
        """(N, 6) features in :data:`FEATURES` order -> (N, J) joint angles inside the limits (rad)."""
        targets = np.asarray(targets, dtype=np.float64)
        raw = self.inverse.predict(targets[:, self._in_order]) if self.arms is None else self._decoupled(targets)
        clamped = np.clip(raw, self.lower, self.upper)
        self.last_clamped = int(np.sum(np.abs(clamped - raw) > 1e-12))
        if self.refine_steps == 0 or len(targets) == 0:
            return clamped
        return self._refine(clamped, targets)

    def _decoupled(self, targets: np.ndarray) -> np.ndarray:
        """Each limb's joints from the inverse given its own hand's features, the other hand's at their mean."""
        result = np.tile(self._hold, (len(targets), 1))
        features = targets[:, self._in_order]
        for c, colour in enumerate(COLOURS):
            mine = np.array([FEATURES.index(n) // 3 == c for n in self.inverse.input_names])
            x = np.where(mine, features, np.asarray(self.inverse.input_mean, dtype=np.float64))
            if len(x):
                result[:, self._own[colour]] = self.inverse.predict(x)[:, self._own[colour]]
        return result

    def _refine(self, start: np.ndarray, targets: np.ndarray) -> np.ndarray:
        import torch

        fwd = self.forward
        out_order = [list(fwd.output_names).index(n) for n in FEATURES]

        def tensor(values: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(values, dtype=np.float32))

        lo, span = tensor(self.lower), tensor(self.upper - self.lower)
        in_mean, in_std = tensor(fwd.input_mean), tensor(fwd.input_std)
        out_mean, out_std = tensor(fwd.output_mean[out_order]), tensor(fwd.output_std[out_order])
        goal = (tensor(targets) - out_mean) / out_std
        weight = tensor([self.size_weight if f.startswith("s_") else 1.0 for f in FEATURES])
        hold = tensor(self._hold)
        own = {c: torch.as_tensor(mask) for c, mask in self._own.items()}
        seen = tensor(self.seen) if self.seen is not None and self.seen_weight > 0 else None
        everything = torch.ones(len(self.lower), dtype=torch.bool)
        limbs = list(own.values()) if own else [everything]

        def nearest(joints: torch.Tensor, poses: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
            """Per step, the distance of the masked joints to the nearest pose, in fractions of their ranges."""
            gap = ((joints[:, None, mask] - poses[None, :, mask]) / span[mask]) ** 2
            return torch.sqrt(gap.sum(dim=2).min(dim=1).values + 1e-12)

        avoid = [
            (own.get(colour, everything), tensor(poses)) for colour, poses in (self.avoid or {}).items() if len(poses)
        ]
        names = list(self.inverse.output_names)
        hidden_terms = [
            (
                torch.as_tensor([names.index(j) for j in hand.joints]),
                tensor(hand.scale),
                tensor(hand.poses),
                # log of the class masks: each class's kernel sum is a logsumexp over its own frames
                torch.log(torch.as_tensor(hand.hidden, dtype=torch.float32)),
                torch.log(torch.as_tensor(~hand.hidden, dtype=torch.float32)),
                hand.bandwidth,
            )
            for hand in self.visibility.values()
            if self.hidden_weight > 0 and hand.hidden.any() and not hand.hidden.all()
        ]
        # A sigmoid keeps every joint strictly inside its limits whatever the steps do.
        fraction = np.clip((start - self.lower) / (self.upper - self.lower), 1e-3, 1 - 1e-3)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            logits = tensor(np.log(fraction / (1 - fraction))).requires_grad_(True)
            optimiser = torch.optim.Adam([logits], lr=0.05)
            network = copy_frozen(fwd.network)
            for _ in range(self.refine_steps):
                joints = lo + span * torch.sigmoid(logits)
                if self.arms is None:
                    predicted = network((joints - in_mean) / in_std)[:, out_order]
                    loss = (weight * (predicted - goal) ** 2).sum(dim=1).mean()
                else:
                    # Each hand's features are predicted from its own limb's joints with every other joint
                    # held, so a hand's error moves only its own limb.
                    loss = torch.zeros(())
                    for c, colour in enumerate(COLOURS):
                        q = torch.where(own[colour], joints, hold)
                        predicted = network((q - in_mean) / in_std)[:, out_order][:, 3 * c : 3 * c + 3]
                        error = weight[3 * c : 3 * c + 3] * (predicted - goal[:, 3 * c : 3 * c + 3]) ** 2
                        loss = loss + error.sum(dim=1).mean()
                if seen is not None:
                    # Stay near a pose where the hands were seen: where the forward model was fitted, and
                    # not behind the robot's own arm (a hidden hand never entered the training data).
                    for mask in limbs:
                        far = torch.relu(nearest(joints, seen, mask) - self.seen_radius)
                        loss = loss + self.seen_weight * (far**2).mean()
                for columns, scale, explored, log_hidden, log_seen, width in hidden_terms:
                    # Off the poses where stage 2's exploration lost this hand: its visibility model's logit
                    # (bhr_learning.stage2.visibility), a kernel classifier over the limb that moves it.
                    gap = (((joints[:, columns] / scale)[:, None, :] - explored[None, :, :]) ** 2).sum(dim=2)
                    log_kernel = -0.5 * gap / width**2
                    lost = torch.logsumexp(log_kernel + log_hidden, dim=1)
                    logit = lost - torch.logsumexp(log_kernel + log_seen, dim=1)
                    loss = loss + self.hidden_weight * (torch.relu(logit - HIDDEN_LOGIT) ** 2).mean()
                for mask, poses in avoid:
                    # Away from where this hand was lost in the rehearsal (behind the robot's own arm).
                    near = torch.relu(AVOID_RADIUS - nearest(joints, poses, mask))
                    loss = loss + AVOID_WEIGHT * (near**2).mean()
                if self.smoothness > 0 and len(joints) > 1:
                    # Per-step change in units of 1 % of each joint's range: keeps one elbow branch.
                    change = (joints[1:] - joints[:-1]) / (0.01 * span)
                    loss = loss + self.smoothness * (change**2).sum(dim=1).mean() * 1e-2
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
            with torch.no_grad():
                result = (lo + span * torch.sigmoid(logits)).numpy().astype(np.float64)
        if self.arms is not None:
            held = ~np.logical_or.reduce(list(self._own.values()))
            result[:, held] = self._hold[held]
        return np.clip(result, self.lower, self.upper)
