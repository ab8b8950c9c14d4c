"""RAPID as the controller reads it: the module parsed (lark, `rapid.lark`), its names resolved, its data checked.

The subset is what the cell writes, and what the virtual controller runs: one `MODULE` of
data declarations (`[LOCAL] CONST|PERS|VAR <type> <name> := <value>;`) and procedures whose
statements are instructions (`MoveL p1, vPath, z1, tool\\WObj:=shoe;`). `check_module` returns
the parsed program or raises `RapidError` with the line, as a controller refuses a module when
it loads it:

- a syntax error (a missing `;` is named on the line that lacks it);
- a name declared twice, or used but not declared (nor predefined: `tool0`, `wobj0`, `load0`,
  `v5` ... `v7000`, `vmax`, `fine`, `z0` ... `z200`), or declared with another type than the
  instruction's argument needs;
- data of the wrong shape for its type (a robtarget is `[[x,y,z],[q1,q2,q3,q4],[cf1,cf4,cf6,cfx],
  [e1..e6]]`, a tooldata `[robhold,[[x,y,z],[q1..q4]],[mass,[cx,cy,cz],[q1..q4],ix,iy,iz]]`, ...),
  an orientation that is not a unit quaternion (within 1e-5, ABB's own check), a tool's load
  without mass;
- an instruction the virtual controller does not run, a wrong number of arguments, an
  optional argument the instruction does not have.

Reachability and confdata are the robot's business (`twin.rapid.read_module`), with the line
of the move.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lark import Lark, Token, Transformer, v_args
from lark.exceptions import UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken

from twin.errors import TwinError

__all__ = ["Ref", "Declaration", "Call", "Procedure", "RapidProgram", "RapidError", "check_module", "parse_module",
           "instruction", "INSTRUCTIONS", "SPEEDS", "ZONES"]


class RapidError(TwinError):
    """A module the controller refuses or cannot run; the message starts with the line where it can."""


@dataclass(frozen=True)
class Ref:
    """A name used as a value, with the line where it stands."""

    name: str
    line: int


@dataclass(frozen=True)
class Declaration:
    name: str
    type: str
    storage: str  # CONST | PERS | VAR
    local: bool
    value: Any  # float, bool, str, Ref or a list of them (an aggregate); None: not initialised
    line: int


@dataclass(frozen=True)
class Call:
    """One instruction: its positional arguments and its optional ones (`\\Name` or `\\Name:=value`)."""

    name: str
    args: tuple[Any, ...]
    optional: dict[str, Any]
    line: int


@dataclass(frozen=True)
class Procedure:
    name: str
    calls: tuple[Call, ...]
    line: int


@dataclass(frozen=True)
class RapidProgram:
    name: str
    declarations: dict[str, Declaration] = field(default_factory=dict)  # by lower-case name
    procedures: dict[str, Procedure] = field(default_factory=dict)  # by lower-case name, in the module's order
    attributes: tuple[str, ...] = ()  # the module's attributes, upper case: ("SYSMODULE",)
    # the global data of the other modules loaded in the task (system modules), by lower-case name
    globals: dict[str, Declaration] = field(default_factory=dict)

    def declaration(self, name: str) -> Declaration | None:
        """The data declared under `name` here, else a global of another module in the task (RAPID's names are
        case-insensitive)."""
        key = name.lower()
        d = self.declarations.get(key)
        return d if d is not None else self.globals.get(key)

    def global_data(self) -> dict[str, Declaration]:
        """What this module declares for the task's other modules: its data not LOCAL, by lower-case name, with
        their values resolved (a global's value is read without this module)."""
        return {k: dataclasses.replace(d, value=self.value(d.value) if d.value is not None else None)
                for k, d in self.declarations.items() if not d.local}

    def value(self, ref: Any) -> Any:
        """A value with names resolved to their declared (or predefined) data."""
        if isinstance(ref, Ref):
            d = self.declaration(ref.name)
            return _PREDEFINED[ref.name.lower()][1] if d is None else self.value(d.value)
        if isinstance(ref, list):
            return [self.value(v) for v in ref]
        return ref


# ----------------------------------------------------------------- predefined data and instructions
SPEEDS = {f"v{v}": [float(v), 500.0, 5000.0, 1000.0] for v in
          (5, 10, 20, 30, 40, 50, 60, 80, 100, 150, 200, 300, 400, 500, 600, 800, 1000, 1500, 2000, 2500, 3000,
           4000, 5000, 6000, 7000)}
SPEEDS["vmax"] = [7000.0, 500.0, 5000.0, 1000.0]
ZONES = {"fine": [True, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}
ZONES.update({f"z{z}": [False, float(max(z, 0.3)), 1.5 * max(z, 0.3), 1.5 * max(z, 0.3), 0.15 * max(z, 0.3),
                        1.5 * max(z, 0.3), 0.15 * max(z, 0.3)]
              for z in (0, 1, 5, 10, 15, 20, 30, 40, 50, 60, 80, 100, 150, 200)})
_POSE0 = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]]
_PREDEFINED: dict[str, tuple[str, Any]] = {  # by lower-case name
    "tool0": ("tooldata", [True, _POSE0, [0.001, [0.0, 0.0, 0.001], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0]]),
    "wobj0": ("wobjdata", [False, True, "", _POSE0, _POSE0]),
    "load0": ("loaddata", [0.0, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0]),
    **{k: ("speeddata", v) for k, v in SPEEDS.items()},
    **{k: ("zonedata", v) for k, v in ZONES.items()},
}

# instruction: (positional argument types, {optional argument: its type, or None for a switch})
_MOVE_OPTIONAL = {"WObj": "wobjdata", "V": "num", "T": "num", "Z": "num", "Conc": None, "ID": "identno"}
INSTRUCTIONS: dict[str, tuple[tuple[str, ...], dict[str, str | None]]] = {
    "MoveJ": (("robtarget", "speeddata", "zonedata", "tooldata"), _MOVE_OPTIONAL),
    "MoveL": (("robtarget", "speeddata", "zonedata", "tooldata"), _MOVE_OPTIONAL),
    "MoveAbsJ": (("jointtarget", "speeddata", "zonedata", "tooldata"), {**_MOVE_OPTIONAL, "NoEOffs": None}),
    "GripLoad": (("loaddata",), {}),
    "ConfL": ((), {"On": None, "Off": None}),
    "ConfJ": ((), {"On": None, "Off": None}),
    "SingArea": ((), {"Wrist": None, "Off": None, "LockAxis4": None}),
    "WaitTime": (("num",), {"InPos": None}),
    "AccSet": (("num", "num"), {}),
    "VelSet": (("num", "num"), {}),
}
_SWITCH_ONE_OF = {"ConfL": ("On", "Off"), "ConfJ": ("On", "Off"), "SingArea": ("Wrist", "Off", "LockAxis4")}


# ----------------------------------------------------------------- shapes of the data types
def _num(v: Any) -> bool:
    return isinstance(v, float)


def _vec(n: int) -> Any:
    return lambda v: isinstance(v, list) and len(v) == n and all(_num(x) for x in v)


def _orient(v: Any) -> bool:
    return _vec(4)(v)


def _pose(v: Any) -> bool:
    return isinstance(v, list) and len(v) == 2 and _vec(3)(v[0]) and _orient(v[1])


def _loaddata(v: Any) -> bool:
    return (isinstance(v, list) and len(v) == 6 and _num(v[0]) and _vec(3)(v[1]) and _orient(v[2])
            and all(_num(x) for x in v[3:]))


def _int_vec(n: int) -> Any:
    return lambda v: _vec(n)(v) and all(float(x).is_integer() for x in v)


_SHAPES: dict[str, tuple[Any, str]] = {
    "num": (_num, "a number"),
    "bool": (lambda v: isinstance(v, bool), "TRUE or FALSE"),
    "string": (lambda v: isinstance(v, str), "a string"),
    "identno": (_num, "a number"),
    "pos": (_vec(3), "[x,y,z]"),
    "orient": (_orient, "[q1,q2,q3,q4]"),
    "pose": (_pose, "[[x,y,z],[q1,q2,q3,q4]]"),
    "confdata": (_int_vec(4), "[cf1,cf4,cf6,cfx] (integers)"),
    "robjoint": (_vec(6), "six joint angles"),
    "extjoint": (_vec(6), "six external axes"),
    "robtarget": (lambda v: isinstance(v, list) and len(v) == 4 and _vec(3)(v[0]) and _orient(v[1])
                  and _int_vec(4)(v[2]) and _vec(6)(v[3]),
                  "[[x,y,z],[q1,q2,q3,q4],[cf1,cf4,cf6,cfx],[e1,e2,e3,e4,e5,e6]]"),
    "jointtarget": (lambda v: isinstance(v, list) and len(v) == 2 and _vec(6)(v[0]) and _vec(6)(v[1]),
                    "[[j1,j2,j3,j4,j5,j6],[e1,e2,e3,e4,e5,e6]]"),
    "loaddata": (_loaddata, "[mass,[cx,cy,cz],[q1,q2,q3,q4],ix,iy,iz]"),
    "tooldata": (lambda v: isinstance(v, list) and len(v) == 3 and isinstance(v[0], bool) and _pose(v[1])
                 and _loaddata(v[2]), "[robhold,[[x,y,z],[q1,q2,q3,q4]],[mass,[cx,cy,cz],[q1,q2,q3,q4],ix,iy,iz]]"),
    "wobjdata": (lambda v: isinstance(v, list) and len(v) == 5 and isinstance(v[0], bool)
                 and isinstance(v[1], bool) and isinstance(v[2], str) and _pose(v[3]) and _pose(v[4]),
                 "[robhold,ufprog,ufmec,[[x,y,z],[q1,q2,q3,q4]],[[x,y,z],[q1,q2,q3,q4]]]"),
    "speeddata": (lambda v: _vec(4)(v) and all(x >= 0.0 for x in v), "[v_tcp,v_ori,v_leax,v_reax] (>= 0)"),
    "zonedata": (lambda v: isinstance(v, list) and len(v) == 7 and isinstance(v[0], bool)
                 and all(_num(x) and x >= 0.0 for x in v[1:]),
                 "[finep,pzone_tcp,pzone_ori,pzone_eax,zone_ori,zone_leax,zone_reax]"),
}
_QUATERNION_TOL = 1e-5  # RobotWare refuses an orientation further than this from a unit quaternion


def _quaternions(type_: str, v: list) -> list[list[float]]:
    """The orientations inside a value of a type."""
    if type_ == "orient":
        return [v]
    if type_ in ("pose", "robtarget"):
        return [v[1]]
    if type_ == "loaddata":
        return [v[2]]
    if type_ == "tooldata":
        return [v[1][1], v[2][2]]
    if type_ == "wobjdata":
        return [v[3][1], v[4][1]]
    return []


# ----------------------------------------------------------------- parsing
@v_args(inline=True)
class _Build(Transformer):
    def NUMBER(self, tok: Token) -> float:  # noqa: N802 - lark's terminal callbacks are named after them
        return float(tok)

    def STRING(self, tok: Token) -> str:  # noqa: N802
        return str(tok)[1:-1]

    def NAME(self, tok: Token) -> Any:  # noqa: N802
        low = str(tok).upper()
        if low in ("TRUE", "FALSE"):
            return low == "TRUE"
        return Ref(str(tok), tok.line)

    def signed(self, v: float) -> float:
        return v

    def negative(self, v: float) -> float:
        return -v

    def aggregate(self, *items: Any) -> list:
        return list(items)


@functools.lru_cache(maxsize=1)
def _parser() -> Lark:
    grammar = (Path(__file__).with_name("rapid.lark")).read_text(encoding="utf-8")
    # the values are built while parsing (an LALR parser applies the transformer inline: no tree in between)
    return Lark(grammar, parser="lalr", propagate_positions=True, maybe_placeholders=False, transformer=_Build())


def _name(v: Any, what: str, line: int) -> str:
    if not isinstance(v, Ref):
        raise RapidError(f"line {line}: {what} must be a name")
    return v.name


@functools.lru_cache(maxsize=256)
def parse_module(text: str) -> RapidProgram:
    """The module's declarations and procedures (no names resolved yet); RapidError on a syntax error.

    Kept for the last 256 texts (the optimiser times a module on the controller, the twin replays it: one
    parse); the program returned is shared, and nothing changes it (`check_module` links a copy)."""
    try:
        tree = _parser().parse(text)
    except UnexpectedInput as e:
        raise RapidError(_syntax_message(text, e)) from None
    module = tree.children[0]
    head = module.children[0]
    attrs = next((tuple(_name(a, "a module attribute", item.meta.line).upper() for a in item.children)
                  for item in module.children[1:] if getattr(item, "data", None) == "attributes"), ())
    program = RapidProgram(_name(head, "the module's name", head.line if isinstance(head, Ref) else 1),
                           attributes=attrs)
    for item in module.children[1:]:
        if getattr(item, "data", None) == "attributes":
            continue
        if item.data == "declaration":
            parts = list(item.children)
            local = isinstance(parts[0], Token) and parts[0].type == "LOCAL"
            if local:
                parts = parts[1:]
            storage, type_ref, name_ref = parts[0], parts[1], parts[2]
            value = parts[3] if len(parts) > 3 else None
            line = item.meta.line
            name = _name(name_ref, "a declaration", line)
            if name.lower() in program.declarations or name.lower() in program.procedures:
                raise RapidError(f"line {line}: {name} is declared twice (first on line "
                                 f"{_first_line(program, name)})")
            program.declarations[name.lower()] = Declaration(name, _name(type_ref, "a data type", line).lower(),
                                                     str(storage).upper(), local, value, line)
        elif item.data == "procedure":
            parts = [p for p in item.children if not (isinstance(p, Token) and p.type == "LOCAL")]
            name = _name(parts[0], "a procedure", item.meta.line)
            if name.lower() in program.procedures or name.lower() in program.declarations:
                raise RapidError(f"line {item.meta.line}: {name} is declared twice (first on line "
                                 f"{_first_line(program, name)})")
            calls = tuple(_call(st) for st in parts[1:])
            program.procedures[name.lower()] = Procedure(name, calls, item.meta.line)
    return program


def _first_line(program: RapidProgram, name: str) -> int:
    d = program.declaration(name)
    return d.line if d is not None else program.procedures[name.lower()].line


def _call(st: Any) -> Call:
    name = _name(st.children[0], "an instruction", st.meta.line)
    args: list[Any] = []
    optional: dict[str, Any] = {}
    if len(st.children) > 1:
        for arg in st.children[1].children:
            for part in arg.children:
                if getattr(part, "data", None) == "optional":
                    key = _name(part.children[0], "an optional argument", st.meta.line)
                    optional[key] = part.children[1] if len(part.children) > 1 else True
                else:
                    args.append(part)
    return Call(name, tuple(args), optional, st.meta.line)


def _syntax_message(text: str, e: UnexpectedInput) -> str:
    line, col = getattr(e, "line", -1), getattr(e, "column", -1)
    ended = isinstance(e, UnexpectedToken) and e.token.type == "$END"
    if isinstance(e, UnexpectedEOF) or line is None or line < 0 or ended:
        last = len(text.rstrip().splitlines()) or 1
        return f"line {last}: syntax error: the module ends too early (ENDPROC or ENDMODULE missing?)"
    if isinstance(e, UnexpectedToken) and "SEMICOLON" in e.expected:
        # the statement before this token lacks its `;`: name the line where it ends
        before = text[: e.token.start_pos].rstrip() if e.token.start_pos is not None else ""
        end_line = before.count("\n") + 1 if before else line
        return f"line {end_line}: syntax error: ';' expected after {before.splitlines()[-1].strip()!r}" \
            if before else f"line {line}: syntax error: ';' expected"
    if isinstance(e, UnexpectedToken):
        return f"line {line}, column {col}: syntax error: unexpected {str(e.token)!r}"
    if isinstance(e, UnexpectedCharacters):
        return f"line {line}, column {col}: syntax error: unexpected character {text[e.pos_in_stream]!r}"
    return f"line {line}: syntax error"


# ----------------------------------------------------------------- checking
def check_module(text: str, loaded: Sequence[RapidProgram] = ()) -> RapidProgram:
    """The parsed module, every name resolved and every value of its type's shape; RapidError otherwise.

    `loaded`: the other modules in the controller's task (the cell's system module of tooldata):
    their global (not LOCAL) data can be used here, as the controller links them.
    """
    program = parse_module(text)
    if loaded:
        shared: dict[str, Declaration] = {}
        for other in loaded:
            if other.name.lower() != program.name.lower():
                shared.update(other.global_data())
        program = dataclasses.replace(program, globals=shared)
    for d in program.declarations.values():
        if d.type not in _SHAPES:
            raise RapidError(f"line {d.line}: {d.name}: the data type {d.type} is not one the virtual controller "
                             f"knows ({', '.join(sorted(_SHAPES))})")
        if d.value is None:
            if d.storage == "CONST":
                raise RapidError(f"line {d.line}: CONST {d.name} needs a value")
            continue
        _check_value(program, d.value, d.type, f"{d.type} {d.name}", d.line)
    for proc in program.procedures.values():
        for call in proc.calls:
            _check_call(program, call)
    return program


def _type_of(program: RapidProgram, ref: Ref) -> str:
    d = program.declaration(ref.name)
    if d is not None:
        return d.type
    if ref.name.lower() in _PREDEFINED:
        return _PREDEFINED[ref.name.lower()][0]
    raise RapidError(f"line {ref.line}: {ref.name} is not declared (nor predefined)")


def _check_value(program: RapidProgram, value: Any, type_: str, what: str, line: int) -> None:
    if isinstance(value, Ref):
        got = _type_of(program, value)
        if got != type_:
            raise RapidError(f"line {value.line}: {what}: {value.name} is a {got}, a {type_} is needed")
        return
    _unresolved(program, value)
    resolved = program.value(value)
    ok, shape = _SHAPES[type_]
    if not ok(resolved):
        raise RapidError(f"line {line}: {what}: not a {type_} ({shape} expected)")
    for q in _quaternions(type_, resolved):
        norm = math.sqrt(sum(x * x for x in q))
        if abs(norm - 1.0) > _QUATERNION_TOL:
            raise RapidError(f"line {line}: {what}: the orientation {q} is not a unit quaternion (|q| = {norm:.6f})")
    if type_ == "tooldata" and not resolved[2][0] > 0.0:
        raise RapidError(f"line {line}: {what}: the tool's load has no mass (tload needs a mass above 0 kg)")


def _unresolved(program: RapidProgram, value: Any) -> None:
    """Names inside an aggregate must be declared (their shapes are checked with the whole)."""
    if isinstance(value, Ref):
        _type_of(program, value)
    elif isinstance(value, list):
        for v in value:
            _unresolved(program, v)


_BY_LOWER = {k.lower(): k for k in INSTRUCTIONS}


def instruction(call: Call) -> str | None:
    """The instruction's own spelling (`MoveL` for `movel`), None if the virtual controller does not run it."""
    return _BY_LOWER.get(call.name.lower())


def _check_call(program: RapidProgram, call: Call) -> None:
    spec = INSTRUCTIONS.get(instruction(call) or "")
    if spec is None:
        raise RapidError(f"line {call.line}: {call.name} is not an instruction the virtual controller runs "
                         f"({', '.join(INSTRUCTIONS)})")
    types, optional = spec
    if len(call.args) != len(types):
        raise RapidError(f"line {call.line}: {call.name} takes {len(types)} arguments "
                         f"({', '.join(types) or 'none'}), got {len(call.args)}")
    for i, (arg, type_) in enumerate(zip(call.args, types, strict=True)):
        _check_value(program, arg, type_, f"{call.name} argument {i + 1}", call.line)
    lower = {k.lower(): k for k in optional}
    for given, value in call.optional.items():
        key = lower.get(given.lower(), given)
        if key not in optional:
            raise RapidError(f"line {call.line}: {call.name} has no optional argument \\{key} "
                             f"({', '.join(chr(92) + k for k in optional) or 'it has none'})")
        want = optional[key]
        if want is None:
            if value is not True:
                raise RapidError(f"line {call.line}: {call.name} \\{key} is a switch: it takes no value")
        else:
            _check_value(program, value, want, f"{call.name} \\{key}", call.line)
    one_of = _SWITCH_ONE_OF.get(instruction(call) or "")
    given = {k.lower() for k in call.optional}
    if one_of is not None and sum(k.lower() in given for k in one_of) != 1:
        raise RapidError(f"line {call.line}: {call.name} needs exactly one of "
                         f"{', '.join(chr(92) + k for k in one_of)}")
