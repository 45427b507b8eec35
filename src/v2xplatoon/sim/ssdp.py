"""SSDP state spaces as data (paper Sec. IV; docs/ssdps.md).

An SSDP says which *fields* of which *vehicles* vehicle ``i`` observes. A field
is a vehicle selector (``self``, ``pred`` = i-1, ``pred2`` = i-2, ``leader``,
``predecessors`` = every j < i, nearest first, ``followers`` = every j > i)
and a tuple of quantities (``e_p``, ``e_v``, ``acc``, ``u`` or ``state``, where
``state`` is S^P1_j: ``[e_p, e_v, acc]`` for a follower and ``[acc]`` for the
leader, whose errors are identically zero).

The observation is the vehicle's own ``[e_p, e_v, acc]`` followed by the
fields in declaration order; an age variant (:func:`with_age`, name ``"P4+age"``)
appends one ``age`` column per other vehicle it observes, in order of first
appearance: the age [steps] of that vehicle's newest message under a V2X channel
(docs/channel.md §4), 0 without a channel. Control inputs ``u_j,k`` are only observable for
predecessors ``j < i`` (coordinated decision order, paper Sec. IV-B). A leader that
broadcasts its plan (``--leader MODEL/preview:H``, docs/leaders.md §4) adds the quantities
``plan1 .. planH`` of the ``leader``: its planned input ``u_0,k+h``; :func:`with_preview`
(name ``"P3+plan3"``) appends them to an SSDP. A vehicle's own past inputs are the quantities
``act1 .. actD`` of ``self``: ``u_i,k-h``, read from its log of sent V2X messages, so they need
a channel (docs/channel.md §4); :func:`with_history` (name ``"P4+act3"``) appends them.

A user adds a topology without editing the package::

    from v2xplatoon.sim.ssdp import SSDP, Field, register_ssdp
    register_ssdp(SSDP("PF3", "PF", (Field("pred", ("acc", "u", "e_p")),), "my variant"))

or declares it as data (a train config's ``[ssdp.NAME]`` table, docs/ssdps.md §5):
:func:`ssdp_from_dict` reads the declaration, :func:`declare_ssdp` registers it or accepts
an identical SSDP already registered, :func:`ssdp_to_dict` writes it back.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.sim.dynamics import PlatoonState

__all__ = [
    "Field",
    "SSDP",
    "SSDP_REGISTRY",
    "register_ssdp",
    "get_ssdp",
    "QUANTITIES",
    "SELECTORS",
    "with_age",
    "without_age",
    "with_preview",
    "without_preview",
    "with_history",
    "is_plan",
    "is_history",
    "history_depth",
    "is_input",
    "DEFAULT_AGE_MAX",
    "BUILTIN_SSDPS",
    "ssdp_from_dict",
    "ssdp_to_dict",
    "declare_ssdp",
    "fields_text",
]

DEFAULT_AGE_MAX = 10
"""Default clip of the age columns [steps] (name suffix ``+age``; ``+ageM`` clips at M)."""

QUANTITIES = ("e_p", "e_v", "acc", "u")
"""Observable per-vehicle quantities, in the order of :func:`observe`'s stacked source."""
SELECTORS = ("self", "pred", "pred2", "leader", "predecessors", "followers")
"""Vehicle selectors relative to the observing vehicle ``i``."""


def is_plan(quantity: str) -> bool:
    """Whether ``quantity`` is ``plan<h>`` (``h >= 1``): the leader's input ``h`` steps ahead."""
    h = quantity.removeprefix("plan")
    return h != quantity and h.isdigit() and int(h) >= 1 and not h.startswith("0")


def is_history(quantity: str) -> bool:
    """Whether ``quantity`` is ``act<h>`` (``h >= 1``): the vehicle's own input ``h`` steps
    back."""
    h = quantity.removeprefix("act")
    return h != quantity and h.isdigit() and int(h) >= 1 and not h.startswith("0")


def is_input(quantity: str) -> bool:
    """Whether ``quantity`` is an input [m/s^2]: a vehicle's ``u``, the leader's planned
    ``plan<h>`` or the vehicle's own past ``act<h>`` (all span ``[u_min, u_max]``)."""
    return quantity == "u" or is_plan(quantity) or is_history(quantity)


def _allowed_quantity(q: str) -> bool:
    return q in QUANTITIES + ("state",) or is_plan(q) or is_history(q)


@dataclass(frozen=True)
class Field:
    """One block of an observation: ``quantities`` of the vehicles chosen by ``vehicles``."""

    vehicles: str
    """One of :data:`SELECTORS`."""
    quantities: tuple[str, ...]
    """Quantities from :data:`QUANTITIES`, or ``"state"`` for S^P1_j."""

    def __post_init__(self) -> None:
        if self.vehicles not in SELECTORS:
            raise ValueError(
                f"Field.vehicles: unknown selector {self.vehicles!r}; allowed: {list(SELECTORS)}"
            )
        for q in self.quantities:
            if not _allowed_quantity(q):
                raise ValueError(
                    f"Field.quantities: unknown quantity {q!r}; "
                    f"allowed: {list(QUANTITIES + ('state',))}, plan1, plan2, ... or "
                    "act1, act2, ..."
                )

    def resolve(self, vehicle: int, n_vehicles: int) -> list[int]:
        """Vehicle indices this field selects for observer ``vehicle``."""
        i = vehicle
        sel = self.vehicles
        if sel == "self":
            return [i]
        if sel == "pred":
            return [i - 1]
        if sel == "pred2":
            return [i - 2]
        if sel == "leader":
            return [0]
        if sel == "predecessors":
            return list(range(i - 1, -1, -1))
        return list(range(i + 1, n_vehicles))  # followers


@dataclass(frozen=True)
class SSDP:
    """A state space: the observer's own S^P1 followed by V2X ``fields``."""

    name: str
    """Registry key, e.g. ``"P4"``."""
    topology: str
    """Information-flow topology it belongs to (``none``, ``PF``, ``PLF``, ``TPF``, ...)."""
    fields: tuple[Field, ...]
    """V2X fields after the own state, in observation order."""
    description: str = ""
    """One-line description for ``v2xplatoon ssdp list``."""
    age_max: int = 0
    """0: no age columns; else one ``age`` column per observed sender, clipped to
    ``0..age_max`` [steps] (:func:`with_age`)."""

    def columns(self, vehicle: int, n_vehicles: int) -> list[tuple[int, str]]:
        """Observation layout as ``(vehicle j, quantity)`` pairs; validates the request.

        Raises ``ValueError`` when the observer is not a follower, a selected
        vehicle does not exist (e.g. ``pred2`` for vehicle 1), a leader error
        is requested explicitly, or ``u`` of a non-predecessor is requested.
        """
        return list(_columns(self, vehicle, n_vehicles))

    def dim(self, vehicle: int, n_vehicles: int) -> int:
        """Observation dimension for observer ``vehicle`` in an ``n_vehicles`` platoon."""
        return len(_columns(self, vehicle, n_vehicles))

    def labels(self, vehicle: int, n_vehicles: int) -> list[str]:
        """Human-readable column names, e.g. ``["e_p[4]", ..., "u[3]"]``."""
        return [f"{q}[{j}]" for j, q in _columns(self, vehicle, n_vehicles)]

    def observe(
        self,
        state: PlatoonState,
        u: NDArray[np.float64],
        vehicle: int,
        plan: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Observation of ``vehicle``: ``(B, dim)``.

        ``state`` fields are ``(B, N)``; ``u`` is ``(B, N)`` and must hold the
        step-``k`` inputs of every predecessor ``j < vehicle`` (other columns
        are ignored). ``plan (B, H)`` is the leader's broadcast plan, read by ``plan<h>``
        columns (``ValueError`` when they need more than the leader broadcasts).
        """
        cols = _columns(self, vehicle, state.acc.shape[1])
        source = {"e_p": state.spacing_error, "e_v": state.speed_error, "acc": state.acc, "u": u}
        out = np.empty((state.acc.shape[0], len(cols)))
        for c, (j, q) in enumerate(cols):  # <= 20 column copies; no (B, 4, N) temporary
            if q == "age" or is_history(q):  # filled from the channel's state
                out[:, c] = 0.0
            elif q in source:
                out[:, c] = source[q][:, j]
            else:
                out[:, c] = _plan_column(self, plan, int(q[4:]))
        return out


def _plan_column(ssdp: SSDP, plan: NDArray[np.float64] | None, h: int) -> NDArray[np.float64]:
    """Column ``h - 1`` of the leader's plan; ``ValueError`` when it is not broadcast."""
    have = 0 if plan is None else plan.shape[1]
    if h > have:
        raise ValueError(
            f"ssdp {ssdp.name}: observes the leader's plan {h} steps ahead, but the leader "
            f"broadcasts {have}; use a leader with a preview, e.g. --leader iid:std=1/preview:{h}"
        )
    assert plan is not None
    return plan[:, h - 1]


@cache
def _columns(ssdp: SSDP, vehicle: int, n_vehicles: int) -> tuple[tuple[int, str], ...]:
    i, n = vehicle, n_vehicles
    if not 1 <= i < n:
        raise ValueError(
            f"vehicle: must be a follower index in 1..{n - 1} for an N = {n} platoon, got {i}"
        )
    cols: list[tuple[int, str]] = [(i, "e_p"), (i, "e_v"), (i, "acc")]
    for f in ssdp.fields:
        for j in f.resolve(i, n):
            if not 0 <= j < n:
                raise ValueError(
                    f"ssdp {ssdp.name}: field {f.vehicles!r} needs vehicle {j}, which does not "
                    f"exist for vehicle = {i} (this SSDP needs vehicle >= {i - j})"
                )
            for q in f.quantities:
                if is_history(q) and f.vehicles != "self":
                    raise ValueError(
                        f"ssdp {ssdp.name}: {q} is a vehicle's own past input; only the "
                        f"'self' selector observes it (field {f.vehicles!r})"
                    )
                if is_plan(q) and j != 0:
                    raise ValueError(
                        f"ssdp {ssdp.name}: {q} is the leader's plan; only the 'leader' "
                        f"selector observes it (field {f.vehicles!r} selects vehicle {j})"
                    )
                if q == "state":
                    cols.extend([(j, "acc")] if j == 0 else [(j, "e_p"), (j, "e_v"), (j, "acc")])
                    continue
                if j == 0 and q in ("e_p", "e_v"):
                    raise ValueError(
                        f"ssdp {ssdp.name}: {q} of the leader is identically zero; "
                        f"use vehicle >= 2 or the 'state' quantity"
                    )
                if q == "u" and j >= i:
                    raise ValueError(
                        f"ssdp {ssdp.name}: u of vehicle {j} is not known to vehicle {i} "
                        f"(only predecessors' inputs are, coordinated decision order)"
                    )
                cols.append((j, q))
    if ssdp.age_max:
        senders = dict.fromkeys(j for j, _ in cols if j != i)
        cols.extend((j, "age") for j in senders)
    return tuple(cols)


SSDP_REGISTRY: dict[str, SSDP] = {}
"""Every registered SSDP by name."""


def register_ssdp(ssdp: SSDP, overwrite: bool = False) -> SSDP:
    """Add ``ssdp`` to the registry; refuses to replace an existing name unless ``overwrite``.

    Names must be Python identifiers (``PF3``, ``my_ssdp``): run folders, ``--ssdps`` lists
    and ``+age`` variants join names with ``-``, ``,`` and ``+``.
    """
    if not (isinstance(ssdp.name, str) and ssdp.name.isidentifier()):
        raise ValueError(
            f"ssdp: a name must be an identifier (letters, digits, _; not starting with a "
            f"digit), got {ssdp.name!r}"
        )
    if ssdp.name in SSDP_REGISTRY and not overwrite:
        raise ValueError(f"ssdp: {ssdp.name!r} is already registered (pass overwrite=True)")
    SSDP_REGISTRY[ssdp.name] = ssdp
    return ssdp


def get_ssdp(name: str | SSDP) -> SSDP:
    """Look up an SSDP by name (an :class:`SSDP` passes through)."""
    if isinstance(name, SSDP):
        return name
    if name in SSDP_REGISTRY:
        return SSDP_REGISTRY[name]
    base, sep, age = name.partition("+age")
    if sep and (age == "" or age.isdigit()) and _known(base):
        return with_age(get_ssdp(base), int(age) if age else DEFAULT_AGE_MAX)
    planned = _variant(name, "plan", is_plan)
    if planned is not None:
        return with_preview(get_ssdp(planned[0]), planned[1])
    past = _variant(name, "act", is_history)
    if past is not None:
        return with_history(get_ssdp(past[0]), past[1])
    try:
        return SSDP_REGISTRY[name]
    except KeyError:
        raise ValueError(
            f"ssdp: unknown SSDP {name!r}; registered: {sorted(SSDP_REGISTRY)}"
        ) from None


def _variant(name: str, quantity: str, test: Callable[[str], bool]) -> tuple[str, int] | None:
    """``(base, h)`` of a name ``"<base>+<quantity><h>"`` whose base is a known SSDP (e.g.
    ``("P3", 2)`` of ``"P3+plan2"``); ``None`` for any other name."""
    base, sep, h = name.rpartition("+" + quantity)
    return (base, int(h)) if sep and test(quantity + h) and _known(base) else None


def _known(name: str) -> bool:
    try:
        get_ssdp(name)
    except ValueError:
        return False
    return True


def with_preview(ssdp: str | SSDP, preview: int) -> SSDP:
    """``ssdp`` observing also the leader's next ``preview`` planned inputs, named
    ``"<name>+plan<H>"``: a field ``leader[plan1..planH]`` after its own fields."""
    s = get_ssdp(ssdp)
    if not (isinstance(preview, int) and preview >= 1):
        raise ValueError(f"preview: H must be an integer >= 1, got {preview!r}")
    if s.age_max:
        raise ValueError(f"ssdp {s.name}: add the plan before the ages ('P3+plan2+age')")
    plan = Field("leader", tuple(f"plan{h}" for h in range(1, preview + 1)))
    text = f" + the leader's next {preview} planned inputs"
    return SSDP(f"{s.name}+plan{preview}", s.topology, (*s.fields, plan), s.description + text)


def without_preview(ssdp: str | SSDP) -> SSDP:
    """The SSDP that ``ssdp`` (``"<name>+plan<H>"``) is the preview variant of
    (:func:`with_preview`'s inverse); ``ssdp`` itself when it is none."""
    s = get_ssdp(ssdp)
    planned = _variant(s.name, "plan", is_plan)
    return s if planned is None else get_ssdp(planned[0])


def with_history(ssdp: str | SSDP, depth: int) -> SSDP:
    """``ssdp`` observing also the vehicle's own last ``depth`` inputs, named
    ``"<name>+act<D>"``: a field ``self[act1..actD]`` (``u_i,k-1 .. u_i,k-D``) after its own
    fields, as the delay-aware state of MTCC augments the state under a late channel."""
    s = get_ssdp(ssdp)
    if not (isinstance(depth, int) and depth >= 1):
        raise ValueError(f"history: D must be an integer >= 1 [steps], got {depth!r}")
    if s.age_max:
        raise ValueError(f"ssdp {s.name}: add the own inputs before the ages ('P4+act3+age')")
    if any(is_history(q) for f in s.fields for q in f.quantities):
        raise ValueError(f"ssdp {s.name}: already observes its own past inputs")
    past = Field("self", tuple(f"act{h}" for h in range(1, depth + 1)))
    text = f" + its own last {depth} inputs"
    return SSDP(f"{s.name}+act{depth}", s.topology, (*s.fields, past), s.description + text)


@cache
def history_depth(ssdp: SSDP, vehicle: int, n_vehicles: int) -> int:
    """How many of its own past inputs ``vehicle`` observes on ``ssdp`` (the largest ``h`` of
    its ``act<h>`` columns; 0: none). Cached, as the layout is: every observation asks."""
    cols = _columns(ssdp, vehicle, n_vehicles)
    return max((int(q[3:]) for _, q in cols if is_history(q)), default=0)


def with_age(ssdp: str | SSDP, age_max: int = DEFAULT_AGE_MAX) -> SSDP:
    """The age variant of ``ssdp``: named ``"<name>+age"`` (``"+age<M>"`` unless the
    default clip), observing also the age of each other vehicle's newest message."""
    s = get_ssdp(ssdp)
    if not (isinstance(age_max, int) and age_max >= 1):
        raise ValueError(f"age_max: must be an integer >= 1 [steps], got {age_max!r}")
    if s.age_max:
        raise ValueError(f"ssdp {s.name}: already has age columns")
    return SSDP(s.name + _age_suffix(age_max), s.topology, s.fields, s.description + _AGES, age_max)


def without_age(ssdp: str | SSDP) -> SSDP:
    """The SSDP without age columns that ``ssdp`` is the age variant of (:func:`with_age`'s
    inverse); ``ssdp`` itself when it has none. Reference controllers act on it: they
    ignore ages."""
    s = get_ssdp(ssdp)
    if not s.age_max:
        return s
    name = s.name.removesuffix(_age_suffix(s.age_max))
    return SSDP(name, s.topology, s.fields, s.description.removesuffix(_AGES))


_AGES = " + ages"  # description suffix of an age variant


def _age_suffix(age_max: int) -> str:
    return "+age" if age_max == DEFAULT_AGE_MAX else f"+age{age_max}"


def _builtin(specs: Iterable[tuple[str, str, tuple[Field, ...], str]]) -> None:
    for name, topology, fields, text in specs:
        register_ssdp(SSDP(name, topology, fields, text))


_PRED = Field("pred", ("acc", "u"))
_builtin(
    [
        ("P1", "none", (), "no V2X: own [e_p, e_v, acc]"),
        ("P2", "PF", (Field("pred", ("acc",)),), "predecessor's acc"),
        ("P3", "PF", (_PRED,), "predecessor's acc and u"),
        ("P4", "PF", (_PRED,), "platoon PF: predecessor's acc and u"),
        ("PF2", "PF", (_PRED, Field("pred", ("e_p", "e_v"))), "PF plus the predecessor's errors"),
        ("PLF", "PLF", (_PRED, Field("leader", ("acc", "u"))), "predecessor and leader"),
        ("TPF", "TPF", (_PRED, Field("pred2", ("state", "u"))), "two predecessors"),
        (
            "TPLF",
            "TPLF",
            (_PRED, Field("pred2", ("state", "u")), Field("leader", ("acc", "u"))),
            "two predecessors and the leader",
        ),
        (
            "P5",
            "all predecessors",
            (Field("predecessors", ("state", "u")),),
            "state and input of every predecessor (nearest first)",
        ),
        (
            "P6",
            "all vehicles",
            (Field("predecessors", ("state", "u")), Field("followers", ("state",))),
            "P5 plus every follower's state",
        ),
    ]
)

BUILTIN_SSDPS: frozenset[str] = frozenset(SSDP_REGISTRY)
"""Names of the SSDPs the package declares (above); the rest of the registry is the user's."""

_DECLARATION_KEYS = ("topology", "description", "fields")


def ssdp_from_dict(name: str, data: Mapping[str, Any]) -> SSDP:
    """The SSDP a ``[ssdp.NAME]`` table declares (docs/ssdps.md §5).

    ``data = {"fields": [{"vehicles": "pred", "quantities": ["acc", "u"]}, ...],
    "topology": "PLF", "description": "..."}``; ``fields`` is required (an empty list is P1's
    information), ``topology`` defaults to ``"custom"``. Errors are one line naming the key,
    e.g. ``ssdp.MYPLF.fields[1].vehicles: unknown selector 'prd'; allowed: [...]``.
    """
    where = f"ssdp.{name}"
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}: needs a table with keys {list(_DECLARATION_KEYS)}")
    unknown = sorted(set(data) - set(_DECLARATION_KEYS))
    if unknown:
        raise ValueError(
            f"{where}: unknown key(s) {unknown}; allowed keys are {list(_DECLARATION_KEYS)}"
        )
    for key in ("topology", "description"):
        if not isinstance(data.get(key, ""), str):
            raise ValueError(f"{where}.{key}: must be a string, got {data[key]!r}")
    if "fields" not in data:
        raise ValueError(
            f'{where}.fields: missing; e.g. fields = [{{ vehicles = "pred", '
            f'quantities = ["acc", "u"] }}] (an empty list observes the own state only)'
        )
    raw = data["fields"]
    if not isinstance(raw, list | tuple):
        raise ValueError(f"{where}.fields: must be a list of tables, got {raw!r}")
    fields = tuple(_field_from_dict(f"{where}.fields[{n}]", f) for n, f in enumerate(raw))
    return SSDP(name, data.get("topology", "custom"), fields, data.get("description", ""))


def _field_from_dict(where: str, data: Any) -> Field:
    keys = ("vehicles", "quantities")
    if not isinstance(data, Mapping) or set(data) != set(keys):
        got = sorted(data) if isinstance(data, Mapping) else repr(data)
        raise ValueError(f"{where}: needs exactly the keys {list(keys)}, got {got}")
    vehicles, quantities = data["vehicles"], data["quantities"]
    if not isinstance(vehicles, str) or vehicles not in SELECTORS:
        raise ValueError(
            f"{where}.vehicles: unknown selector {vehicles!r}; allowed: {list(SELECTORS)}"
        )
    allowed = [*QUANTITIES, "state"]
    if (
        not isinstance(quantities, list | tuple)
        or not quantities
        or any(not (isinstance(q, str) and _allowed_quantity(q)) for q in quantities)
    ):
        raise ValueError(
            f"{where}.quantities: needs a non-empty list of {allowed}, plan1, plan2, ... or "
            f"act1, act2, ..., got {quantities!r}"
        )
    return Field(vehicles, tuple(quantities))


def ssdp_to_dict(ssdp: SSDP) -> dict[str, Any]:
    """The ``[ssdp.NAME]`` table of ``ssdp`` (JSON/TOML-ready); :func:`ssdp_from_dict` reads
    it back."""
    if ssdp.age_max:
        raise ValueError(f"ssdp {ssdp.name}: an age variant is declared by its base SSDP")
    return {
        "topology": ssdp.topology,
        "description": ssdp.description,
        "fields": [{"vehicles": f.vehicles, "quantities": list(f.quantities)} for f in ssdp.fields],
    }


def declare_ssdp(ssdp: SSDP) -> SSDP:
    """Register ``ssdp``, or accept it when the registry holds one of that name observing the
    same fields (a run folder's declaration read again); returns the registered SSDP.

    Two SSDPs with one name and other fields would make a policy file (which stores its
    SSDP by name) ambiguous, so that is refused in one line naming both declarations.
    """
    known = SSDP_REGISTRY.get(ssdp.name)
    if known is None:
        return register_ssdp(ssdp)
    if known.fields != ssdp.fields or known.age_max != ssdp.age_max:
        kind = "built-in" if ssdp.name in BUILTIN_SSDPS else "registered"
        raise ValueError(
            f"ssdp.{ssdp.name}: clashes with the {kind} SSDP {ssdp.name!r}, which observes "
            f"{fields_text(known)}, not {fields_text(ssdp)}; choose another name"
        )
    return known


def fields_text(ssdp: SSDP) -> str:
    """The observation in one line, e.g. ``self[e_p,e_v,acc] + pred[acc,u]``
    (``v2xplatoon ssdp list``)."""
    return "self[e_p,e_v,acc]" + "".join(
        f" + {f.vehicles}[{','.join(f.quantities)}]" for f in ssdp.fields
    )
