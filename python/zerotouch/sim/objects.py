"""Graspable objects of the MuJoCo benchmark scene.

An :class:`ObjectSpec` fixes everything the physics needs to know about one object:
geometry, mass, friction, contact compliance and a fragility limit. The catalogue
(:data:`CATALOG`) holds the objects used by the benchmark conditions and the
training-only objects of the dataset generator (:data:`TRAINING_OBJECTS`); ``"bottle"``
and ``"bottle_filled"`` look identical (same geometry and colour, same
``appearance``) and differ only in their hidden content mass.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import numpy as np

Shape = Literal["box", "cylinder"]


@dataclass(frozen=True)
class ObjectSpec:
    """One graspable rigid object with soft contacts.

    Attributes:
        name: catalogue name (``"box"``, ``"bottle"``, ...).
        shape: ``"box"`` or ``"cylinder"``.
        size: box half-extents ``(hx, hy, hz)`` in m, or cylinder ``(radius,
            half_length)`` in m (MuJoCo's conventions).
        mass: total mass in kg (shell plus any hidden content).
        friction: sliding friction coefficient of the object's surface.
        torsional_friction: torsional friction coefficient (m) of its contacts.
        solref: MuJoCo contact ``solref`` (time constant s, damping ratio); a larger
            time constant is a softer, more compliant surface.
        solimp: MuJoCo contact ``solimp`` (5 numbers).
        compression_limit: fragility, N. A trial whose peak pad normal force
            exceeds it counts as *damaged* (crushed can, dented bottle).
        lying: cylinders only; ``True`` lays the axis along world x (a bottle on
            its side), ``False`` stands it upright.
        appearance: what the object looks like. Objects with the same appearance
            are indistinguishable to a camera (``bottle`` vs ``bottle_filled``).
        rgba: display colour.
    """

    name: str
    shape: Shape
    size: tuple[float, ...]
    mass: float
    friction: float
    torsional_friction: float = 0.006
    solref: tuple[float, float] = (0.004, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.002, 0.5, 2.0)
    compression_limit: float = float("inf")
    lying: bool = False
    appearance: str = ""
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)

    def __post_init__(self) -> None:
        if self.shape not in ("box", "cylinder"):
            raise ValueError(f"shape: expected 'box' or 'cylinder', found {self.shape!r}")
        expected = 3 if self.shape == "box" else 2
        if len(self.size) != expected or min(self.size) <= 0.0:
            raise ValueError(
                f"size: expected {expected} positive half-sizes for a {self.shape}, "
                f"found {self.size!r}"
            )
        if not self.mass > 0.0:
            raise ValueError(f"mass: expected > 0 kg, found {self.mass!r}")
        if not self.friction > 0.0:
            raise ValueError(f"friction: expected > 0, found {self.friction!r}")
        if not self.compression_limit > 0.0:
            raise ValueError(
                f"compression_limit: expected > 0 N, found {self.compression_limit!r}"
            )

    @property
    def half_width(self) -> float:
        """Half of the object's extent along the pinch axis (world y), m."""
        return self.size[1] if self.shape == "box" else self.size[0]

    @property
    def half_height(self) -> float:
        """Half of the object's vertical extent when resting on the table, m."""
        if self.shape == "box":
            return self.size[2]
        return self.size[0] if self.lying else self.size[1]

    @property
    def half_length(self) -> float:
        """Half of the object's extent along world x, m (the off-center axis)."""
        if self.shape == "box":
            return self.size[0]
        return self.size[1] if self.lying else self.size[0]

    def replace(self, **changes: object) -> ObjectSpec:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def perturbed(self, rng: np.random.Generator, *, scale: float = 1.0) -> ObjectSpec:
        """A seeded physical variation of this object (same appearance).

        Mass varies by +-8 %, friction by +-12 %, size by +-3 %, compliance by
        +-20 % and the compression limit by +-8 % (uniform, times ``scale``).

        Args:
            rng: the random generator (consumed in a fixed order).
            scale: multiplies every relative range; 0 returns an equal copy.

        Returns:
            The perturbed :class:`ObjectSpec`.
        """

        def jitter(rel: float) -> float:
            return float(1.0 + scale * rel * rng.uniform(-1.0, 1.0))

        size_f = jitter(0.03)
        return self.replace(
            mass=self.mass * jitter(0.08),
            friction=self.friction * jitter(0.12),
            size=tuple(s * size_f for s in self.size),
            solref=(self.solref[0] * jitter(0.20), self.solref[1]),
            compression_limit=self.compression_limit * jitter(0.08),
        )


BOX = ObjectSpec(
    name="box",
    shape="box",
    size=(0.030, 0.025, 0.050),
    mass=0.20,
    friction=0.60,
    solref=(0.006, 1.0),
    compression_limit=45.0,
    appearance="box",
    rgba=(0.75, 0.55, 0.30, 1.0),
)
"""A sturdy cardboard box (seen object), stood upright, pinched across its 5 cm
width; it survives the gripper's stall force."""

BOTTLE = ObjectSpec(
    name="bottle",
    shape="cylinder",
    size=(0.032, 0.100),
    mass=0.18,
    friction=0.50,
    solref=(0.008, 1.0),
    compression_limit=18.0,
    lying=True,
    appearance="bottle",
    rgba=(0.95, 0.55, 0.70, 1.0),
)
"""An empty thin-walled plastic bottle (seen object), lying on its side."""

BOTTLE_FILLED = BOTTLE.replace(
    name="bottle_filled",
    mass=0.62,
    compression_limit=26.0,
)
"""The same bottle filled with water: same look, +0.44 kg hidden content mass; the
content also stiffens the wall a little (higher compression limit)."""

CAN = ObjectSpec(
    name="can",
    shape="cylinder",
    size=(0.037, 0.060),
    mass=0.34,
    friction=0.45,
    solref=(0.005, 1.0),
    compression_limit=24.0,
    lying=False,
    appearance="can",
    rgba=(0.55, 0.30, 0.20, 1.0),
)
"""A coffee can (unseen object), standing upright: thin tin wall that dents."""

# Training-only objects of the dataset generator (zerotouch.datasets.generator):
# variety in size, shape, mass, friction, fragility and colour, so that a learned
# model does not see only the benchmark's two seen objects. None of them is the can
# or the bottle (the benchmark's unseen object and its off-centre/filled shifts).

BOX_SMALL = ObjectSpec(
    name="box_small",
    shape="box",
    size=(0.022, 0.018, 0.040),
    mass=0.12,
    friction=0.70,
    solref=(0.005, 1.0),
    compression_limit=30.0,
    appearance="small box",
    rgba=(0.25, 0.45, 0.85, 1.0),
)
"""A small light box (spice box)."""

BOX_HEAVY = ObjectSpec(
    name="box_heavy",
    shape="box",
    size=(0.034, 0.030, 0.045),
    mass=0.50,
    friction=0.55,
    solref=(0.005, 1.0),
    compression_limit=60.0,
    appearance="heavy box",
    rgba=(0.45, 0.45, 0.48, 1.0),
)
"""A heavy sturdy box (a boxed tool)."""

CARTON = ObjectSpec(
    name="carton",
    shape="box",
    size=(0.032, 0.033, 0.060),
    mass=0.38,
    friction=0.45,
    solref=(0.007, 1.0),
    compression_limit=30.0,
    appearance="carton",
    rgba=(0.92, 0.92, 0.88, 1.0),
)
"""A juice carton, full: soft wall, fairly heavy."""

SOAP = ObjectSpec(
    name="soap",
    shape="box",
    size=(0.036, 0.022, 0.032),
    mass=0.14,
    friction=0.32,
    solref=(0.004, 1.0),
    compression_limit=35.0,
    appearance="soap bar",
    rgba=(0.55, 0.85, 0.55, 1.0),
)
"""A slippery bar of soap."""

JAR = ObjectSpec(
    name="jar",
    shape="cylinder",
    size=(0.030, 0.045),
    mass=0.30,
    friction=0.50,
    solref=(0.004, 1.0),
    compression_limit=40.0,
    lying=False,
    appearance="jar",
    rgba=(0.30, 0.65, 0.60, 1.0),
)
"""A small glass jar, standing upright."""

CUP = ObjectSpec(
    name="cup",
    shape="cylinder",
    size=(0.040, 0.050),
    mass=0.12,
    friction=0.55,
    solref=(0.009, 1.0),
    compression_limit=14.0,
    lying=False,
    appearance="cup",
    rgba=(0.95, 0.85, 0.35, 1.0),
)
"""A paper cup, standing upright: soft and fragile."""

TUBE = ObjectSpec(
    name="tube",
    shape="cylinder",
    size=(0.024, 0.080),
    mass=0.10,
    friction=0.60,
    solref=(0.007, 1.0),
    compression_limit=14.0,
    lying=True,
    appearance="tube",
    rgba=(0.85, 0.35, 0.30, 1.0),
)
"""A thin plastic tube lying on its side (a sunscreen tube)."""

FLASK = ObjectSpec(
    name="flask",
    shape="cylinder",
    size=(0.036, 0.090),
    mass=0.45,
    friction=0.45,
    solref=(0.005, 1.0),
    compression_limit=32.0,
    lying=True,
    appearance="flask",
    rgba=(0.35, 0.40, 0.75, 1.0),
)
"""A heavy metal flask lying on its side."""

# Hidden-content variants of three training containers: the same look (same
# appearance, geometry and colour) with more content mass, as the filled bottle is
# to the bottle. Opt-in training data (protocol.CONTENT_VARIANT_CONDITIONS,
# `zerotouch generate --content-variants`): they show a model that an object's look
# does not fix its weight, so that the asymmetric F* loss asks for the force that
# holds most of an appearance's variants. None is a benchmark object or the bottle.
CUP_FILLED = CUP.replace(name="cup_filled", mass=0.24, compression_limit=16.0)
"""The paper cup holding 0.12 kg of coffee; the liquid stiffens its wall a little."""

JAR_FILLED = JAR.replace(name="jar_filled", mass=0.48, compression_limit=44.0)
"""The glass jar full of jam."""

TUBE_FILLED = TUBE.replace(name="tube_filled", mass=0.26, compression_limit=17.0)
"""The plastic tube full of cream, lying on its side."""

TRAINING_OBJECTS = (
    "box_small",
    "box_heavy",
    "carton",
    "soap",
    "jar",
    "cup",
    "tube",
    "flask",
    "cup_filled",
    "jar_filled",
    "tube_filled",
)
"""The catalogue objects only the dataset generator uses (never a benchmark
condition's object). The last three are hidden-content variants: each looks like
one of the others (``cup``, ``jar``, ``tube``) and weighs more."""

CATALOG: dict[str, ObjectSpec] = {
    o.name: o
    for o in (
        BOX,
        BOTTLE,
        BOTTLE_FILLED,
        CAN,
        BOX_SMALL,
        BOX_HEAVY,
        CARTON,
        SOAP,
        JAR,
        CUP,
        TUBE,
        FLASK,
        CUP_FILLED,
        JAR_FILLED,
        TUBE_FILLED,
    )
}
"""Every catalogue object by name."""


def get_object(name: str) -> ObjectSpec:
    """The catalogue object called ``name``.

    Args:
        name: one of ``CATALOG``'s keys.

    Returns:
        The :class:`ObjectSpec`.

    Raises:
        ValueError: unknown name.
    """
    try:
        return CATALOG[name]
    except KeyError:
        raise ValueError(
            f"object: expected one of {sorted(CATALOG)}, found {name!r}"
        ) from None
