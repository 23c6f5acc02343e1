"""Which recipe each step of the pipeline follows: ours, or the released AvatarJLM pipeline's.

Where our default and the released pipeline differ, the difference is one field of :class:`Recipe`
(docs/protocol.md describes each step). The paper protocols (``amass-p1``, ``amass-p2-*``, ``amass-p3``)
and ``--paper-mode`` imports run :data:`RELEASED`, so that their numbers are comparable with published
tables; the CMU sample protocols run :data:`OURS`. Every field can be overridden, and every result records
the recipe it ran under (metrics.json ``recipe``, one line of summary.md).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

RESAMPLE_MODES: tuple[str, ...] = ("slerp", "stride")
CONTACT_RECIPES: tuple[str, ...] = ("ours", "released")
ROTATION_READINGS: tuple[str, ...] = ("gram-schmidt", "released")
BODIES: tuple[str, ...] = ("paper", "true-shape")


@dataclass(frozen=True)
class Recipe:
    """One choice per step where the released pipeline and ours differ.

    Attributes:
        resample: ``"slerp"`` (real resampling to the target rate) or ``"stride"`` (keep every
            round(fps/target)-th frame and label it the target rate, as released).
        min_frames: clips with fewer frames after resampling are skipped (released: 11, i.e. <= 10 skipped;
            ours: 2, what velocities need).
        contacts: the floor and contact-label rule, ``"ours"`` or ``"released"`` (docs/protocol.md, step 2).
        rotation_reading: how a predicted 6D pose is read for placement and metrics: ``"gram-schmidt"``
            or ``"released"`` (raw matrix -> quaternion -> axis-angle -> Rodrigues).
        body: AMASS bodies: ``"paper"`` (the male model, zero betas, as released) or ``"true-shape"``
            (each clip's gender and betas).
    """

    resample: str = "slerp"
    min_frames: int = 2
    contacts: str = "ours"
    rotation_reading: str = "gram-schmidt"
    body: str = "paper"

    def __post_init__(self) -> None:
        for name, allowed in (
            ("resample", RESAMPLE_MODES),
            ("contacts", CONTACT_RECIPES),
            ("rotation_reading", ROTATION_READINGS),
            ("body", BODIES),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"recipe: {name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}"
                )
        if isinstance(self.min_frames, bool) or not isinstance(self.min_frames, int) or self.min_frames < 2:
            raise ValueError(f"recipe: min_frames must be a whole number >= 2, got {self.min_frames!r}")

    def with_(self, **changes: Any) -> Recipe:
        """A copy with the fields given (None values are ignored: "not overridden")."""
        return replace(self, **{k: v for k, v in changes.items() if v is not None})

    def differences(self) -> dict[str, tuple[Any, Any]]:
        """field -> (this value, the released value) where they differ."""
        return {
            f.name: (getattr(self, f.name), getattr(RELEASED, f.name))
            for f in fields(self)
            if getattr(self, f.name) != getattr(RELEASED, f.name)
        }

    def describe(self, body: bool = True) -> str:
        """One line for summaries: every field, and whether the whole is the released recipe. ``body``:
        the data are AMASS bodies (on other motion the body field does not apply and is left out)."""
        shown = {k: v for k, v in asdict(self).items() if body or k != "body"}
        parts = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in shown.items())
        differs = [k for k in self.differences() if k in shown]
        if not differs:
            return f"released AvatarJLM recipe ({parts})"
        return f"{parts}; differs from the released recipe in: {', '.join(differs)}"


OURS = Recipe()
RELEASED = Recipe(
    resample="stride", min_frames=11, contacts="released", rotation_reading="released", body="paper"
)


def recipe_for(paper: bool, **overrides: Any) -> Recipe:
    """The default recipe of a protocol (``paper``: one of the paper protocols), fields overridden where
    given (None: not overridden)."""
    return (RELEASED if paper else OURS).with_(**overrides)
