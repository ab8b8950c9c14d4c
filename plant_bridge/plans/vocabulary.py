"""The words of the macro-language: steps, keys, units and how tool words name cell tools.

This is the language itself, the same for every cell. What a particular cell can do
(its rollers' speed ranges, waxes, creams, solvents, shoe templates) comes from the
cell's configuration through `PlanContext`.

Step signatures (`T` a tool word, `D` a duration, `k=` keys; `[]` optional):

    cream   [T]  amount=ml  [cream=NAME]  [force=N]  paths=P     T defaults to `sponge`
    dry     D                                                    D in s, min or h
    brush   T    speed=rpm  [wax=NAME]    force=N    paths=P     T is a roller: hard, soft
    polish  T    speed=rpm  [wax=NAME]    force=N    paths=P
    spray   [T]  solvent=NAME                        paths=P     T defaults to `spray-gun`

Every contact step may also say `tilt=Ndeg` (0 to 30): how far the tool may turn off the
template's direction on that step; without it the tool's default in config holds.

`paths=` is a comma list of trajectory templates of the shoe type, or `all`. Speed and
paths are never defaulted: a plan states its set points, so its hash pins them down.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

__all__ = [
    "ALL_PATHS",
    "UNITS",
    "UNIT_KINDS",
    "KeySpec",
    "KEYS",
    "KEY_ORDER",
    "MAX_TILT_DEG",
    "StepSpec",
    "STEPS",
    "KEYWORDS",
    "tool_name",
    "tool_word",
]

ALL_PATHS = "all"

# unit -> (quantity kind, factor to the canonical unit of that kind)
UNITS = MappingProxyType(
    {
        "ml": ("volume", 1.0),
        "rpm": ("speed", 1.0),
        "N": ("force", 1.0),
        "s": ("time", 1.0),
        "min": ("time", 60.0),
        "h": ("time", 3600.0),
        "deg": ("angle", 1.0),
    }
)

# quantity kind -> the units a person may write, for messages
UNIT_KINDS = MappingProxyType(
    {
        "volume": ("ml",),
        "speed": ("rpm",),
        "force": ("N",),
        "time": ("s", "min", "h"),
        "angle": ("deg",),
    }
)


@dataclass(frozen=True)
class KeySpec:
    """A `key=value` argument: the `Step` field it fills and the value it takes."""

    key: str
    field: str
    kind: str  # "quantity" | "name" | "names"
    unit_kind: str | None = None  # for quantities
    example: str = ""


KEYS = MappingProxyType(
    {
        "speed": KeySpec("speed", "speed_rpm", "quantity", "speed", "speed=500rpm"),
        "amount": KeySpec("amount", "amount_ml", "quantity", "volume", "amount=1.5ml"),
        "force": KeySpec("force", "force_n", "quantity", "force", "force=40N"),
        "wax": KeySpec("wax", "wax", "name", None, "wax=filling"),
        "cream": KeySpec("cream", "cream", "name", None, "cream=black"),
        "solvent": KeySpec("solvent", "solvent", "name", None, "solvent=protective"),
        "tilt": KeySpec("tilt", "tilt_deg", "quantity", "angle", "tilt=10deg"),
        "paths": KeySpec("paths", "paths", "names", None, "paths=toe,vamp"),
    }
)

# The canonical order of keys on a step line (the contract's order for its example).
KEY_ORDER: tuple[str, ...] = ("speed", "amount", "cream", "wax", "solvent", "force", "tilt", "paths")
MAX_TILT_DEG = 30.0  # `tilt=` takes 0 to this many degrees


@dataclass(frozen=True)
class StepSpec:
    """What a step word takes."""

    name: str
    tool_kind: str | None  # the cell tool kind it needs: "roller" | "sponge" | "spray" | None
    tool_required: bool
    default_tool: str | None
    required: frozenset[str]
    optional: frozenset[str]
    duration: bool = False  # takes one positional duration (dry)
    wets: bool = False  # leaves the shoe wet: a dry must follow before brushing
    needs_dry_shoe: bool = False  # brushing or polishing a wet shoe is an error
    example: str = ""

    @property
    def keys(self) -> frozenset[str]:
        return self.required | self.optional

    @property
    def contact(self) -> bool:
        """Whether the robot runs paths on a tool for this step."""
        return "paths" in self.required


def _spec(
    name: str,
    kind: str | None,
    tool_required: bool,
    default: str | None,
    required: str,
    optional: str = "",
    **kw: object,
) -> StepSpec:
    return StepSpec(name, kind, tool_required, default, frozenset(required.split()), frozenset(optional.split()), **kw)  # type: ignore[arg-type]


STEPS = MappingProxyType(
    {
        "cream": _spec(
            "cream",
            "sponge",
            False,
            "sponge",
            "amount paths",
            "cream force tilt",
            wets=True,
            example="cream sponge amount=1.5ml paths=toe,vamp",
        ),
        "dry": _spec("dry", None, False, None, "", duration=True, example="dry 10min"),
        "brush": _spec(
            "brush",
            "roller",
            True,
            None,
            "speed force paths",
            "wax tilt",
            needs_dry_shoe=True,
            example="brush hard speed=500rpm wax=filling force=40N paths=toe",
        ),
        "polish": _spec(
            "polish",
            "roller",
            True,
            None,
            "speed force paths",
            "wax tilt",
            needs_dry_shoe=True,
            example="polish soft speed=750rpm wax=high-gloss force=25N paths=toe",
        ),
        "spray": _spec(
            "spray",
            "spray",
            False,
            "spray-gun",
            "solvent paths",
            "tilt",
            wets=True,
            example="spray solvent=protective paths=all",
        ),
    }
)

KEYWORDS = frozenset({"plan", "upper", "end", "include"})

_ROLLER_SUFFIX = "-brush"


def tool_name(step: str, word: str | None) -> str | None:
    """The cell tool a tool word names: `brush hard` -> `hard-brush`, `cream sponge` -> `sponge`.

    Rollers are written by their short word (`hard`, `soft`) or their full name; other
    tools by their name. Without a word, the step's default tool (or None).
    """
    spec = STEPS.get(step)
    if word is None:
        return spec.default_tool if spec else None
    if spec is not None and spec.tool_kind == "roller" and not word.endswith(_ROLLER_SUFFIX):
        return word + _ROLLER_SUFFIX
    return word


def tool_word(step: str, tool: str | None) -> str | None:
    """The word the canonical form writes for `tool` (None: write nothing)."""
    spec = STEPS.get(step)
    if tool is None or spec is None:
        return None
    if spec.tool_kind == "roller" and tool.endswith(_ROLLER_SUFFIX) and len(tool) > len(_ROLLER_SUFFIX):
        short = tool[: -len(_ROLLER_SUFFIX)]
        return short if not short.endswith(_ROLLER_SUFFIX) else tool
    if spec.tool_kind == "spray" and tool == spec.default_tool:
        return None
    return tool
