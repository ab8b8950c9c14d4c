"""The variables of every FMU in `fmus/`, and the generator of their interface files.

Each unit's `modelDescription.xml` (the FMI 2.0 interface) and `sources/variables.h`
(the value references and start values its C code uses) are written from the tables
below, so the two never disagree. Both outputs are committed as sources; after editing a
table run

    python fmus/describe.py

and commit the regenerated files (a test checks that they are up to date). The build
(`twin.fmu.build`) never runs this script; it compiles what is committed.

Value references are unique across base types: Reals first, then Integers, then
Booleans, in the order of the table.
"""

from __future__ import annotations

import hashlib
import sys
import uuid
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

__all__ = ["Var", "Unit", "UNITS", "model_description", "variables_header", "main"]

HERE = Path(__file__).resolve().parent
STORAGES = 18


@dataclass(frozen=True)
class Var:
    name: str  # FMI name; "{i}" is expanded 1..count for arrays
    type: str  # "Real" | "Integer" | "Boolean"
    causality: str  # "parameter" | "input" | "output"
    start: float | int | bool | None
    description: str
    count: int = 0  # 0: a scalar, n: an array storage[1..n]

    def names(self) -> list[str]:
        if self.count:
            return [self.name.replace("{i}", str(i)) for i in range(1, self.count + 1)]
        return [self.name]

    @property
    def c_name(self) -> str:
        return self.name.replace("[{i}]", "").replace(".", "_").upper()


@dataclass(frozen=True)
class Unit:
    name: str
    identifier: str
    description: str
    variables: tuple[Var, ...]
    work: int  # doubles of internal state beyond the variables
    stop_time: float = 10.0

    def flat(self) -> list[tuple[str, Var]]:
        order = {"Real": 0, "Integer": 1, "Boolean": 2}
        vs = sorted(self.variables, key=lambda v: order[v.type])  # stable within a type
        return [(n, v) for v in vs for n in v.names()]

    def guid(self) -> str:
        digest = hashlib.sha256(repr(self).encode()).hexdigest()
        return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"finishing-cell/{self.identifier}/{digest}")) + "}"


P, I, O = "parameter", "input", "output"

UNITS: tuple[Unit, ...] = (
    Unit(
        "brush-drive",
        "brush_drive",
        "Felt-roller drive: speed-controlled motor and inertia, load torque from the contact force",
        (
            Var("time_constant_s", "Real", P, 0.5, "first-order time constant of the closed speed loop"),
            Var("inertia_kgm2", "Real", P, 0.06, "roller, shaft and motor inertia seen at the roller"),
            Var("motor_max_torque_nm", "Real", P, 16.0, "the drive's torque limit"),
            Var("compliance_n_per_mm", "Real", P, 2.1, "felt stiffness: contact force per mm of pressing"),
            Var(
                "friction_coefficient",
                "Real",
                P,
                2.0,
                "tangential over normal contact force (80 N at 75 mm gives 12 Nm)",
            ),
            Var("max_force_n", "Real", P, 80.0, "contact force above which `overload` is set"),
            Var("max_torque_nm", "Real", P, 12.0, "load torque above which `overload` is set"),
            Var("fixed_step_s", "Real", P, 0.01, "the fixed integration step inside a communication step"),
            Var("speed_setpoint_rpm", "Real", I, 0.0, "the PLC's speed set point"),
            Var(
                "pressing_depth_mm",
                "Real",
                I,
                0.0,
                "how deep the shoe presses into the felt (<= 0: no contact)",
            ),
            Var("radius_mm", "Real", I, 75.0, "the felt roller's present radius"),
            Var("speed_rpm", "Real", O, None, "roller speed"),
            Var("force_n", "Real", O, None, "normal contact force"),
            Var("torque_nm", "Real", O, None, "the drive's torque (what its current shows)"),
            Var("load_torque_nm", "Real", O, None, "friction torque of the contact on the roller"),
            Var("contact_power_w", "Real", O, None, "power dissipated in the contact (wears the felt)"),
            Var("overload", "Boolean", O, None, "force or load torque above the paper's maxima"),
            Var("torque_limited", "Boolean", O, None, "the drive runs at its torque limit"),
        ),
        work=1,
    ),
    Unit(
        "roller-wear",
        "roller_wear",
        "Felt-roller wear against contact work, and the wax unit's stepper feed and remaining wax",
        (
            Var("initial_radius_mm", "Real", P, 75.0, "radius of a new felt roller"),
            Var("core_radius_mm", "Real", P, 40.0, "the hub: the felt cannot wear below it"),
            Var("wear_rate_mm_per_kj", "Real", P, 2.0e-4, "radius lost per kJ of contact work"),
            Var("stick_length_mm", "Real", P, 120.0, "length of a new wax stick"),
            Var("stepper_speed_mm_per_s", "Real", P, 2.0, "feed speed of the wax stepper"),
            Var("steps_per_mm", "Real", P, 200.0, "stepper resolution"),
            Var("fixed_step_s", "Real", P, 0.1, "the fixed integration step inside a communication step"),
            Var(
                "start_wear_mm",
                "Real",
                P,
                0.0,
                "felt radius already worn off when this instance starts (a restarted plant's roller)",
            ),
            Var(
                "start_wax_fed_mm",
                "Real",
                P,
                0.0,
                "wax already fed from the present stick when this instance starts (a restarted plant's)",
            ),
            Var("contact_power_w", "Real", I, 0.0, "power dissipated in the felt's contact"),
            Var("wax_feed_command_mm", "Real", I, 0.0, "total wax feed the PLC has commanded (a counter)"),
            Var("radius_mm", "Real", O, None, "felt radius (the unit's radius sensor)"),
            Var("wax_left_mm", "Real", O, None, "wax stick left (the unit's wax sensor)"),
            Var("wax_fed_mm", "Real", O, None, "wax fed from the present stick"),
            Var("contact_work_kj", "Real", O, None, "contact work since this instance started"),
            Var("wax_refills", "Integer", I, 0, "count of wax sticks replaced; a change loads a new stick"),
            Var("stepper_steps", "Integer", O, None, "stepper position on the present stick"),
            Var("wax_empty", "Boolean", O, None, "the stick is used up"),
            Var("feeding", "Boolean", O, None, "the stepper is moving"),
        ),
        work=4,
    ),
    Unit(
        "cream-dosage",
        "cream_dosage",
        "Cream machine: pneumatic dosage cylinder (stroke gives volume) and the sponge's a.c. motor",
        (
            Var("dose_ml_per_mm", "Real", P, 0.25, "cream volume per mm of cylinder stroke"),
            Var("max_stroke_mm", "Real", P, 20.0, "the cylinder's adjustable extension at most"),
            Var("extend_speed_mm_per_s", "Real", P, 10.0, "extension speed (flow-controlled)"),
            Var("retract_speed_mm_per_s", "Real", P, 25.0, "retraction speed (refills from the container)"),
            Var("container_ml", "Real", P, 5000.0, "cream in a full pressurised container"),
            Var("sponge_nominal_rev_per_s", "Real", P, 3.0, "sponge speed of the geared a.c. motor"),
            Var("sponge_time_constant_s", "Real", P, 0.4, "the sponge's spin-up time constant"),
            Var("fixed_step_s", "Real", P, 0.01, "the fixed integration step inside a communication step"),
            Var(
                "start_cream_used_ml",
                "Real",
                P,
                0.0,
                "cream already taken from the present container when this instance starts (a restarted plant's)",
            ),
            Var("dose_request_ml", "Real", I, 0.0, "total cream the PLC has requested (a counter)"),
            Var("stroke_mm", "Real", O, None, "cylinder extension"),
            Var("dosed_ml", "Real", O, None, "total cream dosed onto the sponge"),
            Var("cream_left_ml", "Real", O, None, "cream left in the container"),
            Var("sponge_rev_per_s", "Real", O, None, "sponge speed"),
            Var(
                "container_refills",
                "Integer",
                I,
                0,
                "count of containers replaced; a change loads a full one",
            ),
            Var("sponge_on", "Boolean", I, False, "the sponge's motor contactor"),
            Var("dosing", "Boolean", O, None, "a stroke is under way or requested cream is pending"),
            Var("container_empty", "Boolean", O, None, "no cream left"),
        ),
        work=7,
    ),
    Unit(
        "drying",
        "drying",
        "Drying of cream or solvent on the shoes in the storages, against air temperature and humidity",
        (
            Var("cream_nominal_s", "Real", P, 600.0, "time to reach dry_threshold at the reference air"),
            Var("solvent_nominal_s", "Real", P, 600.0, "time to reach dry_threshold at the reference air"),
            Var("dry_threshold", "Real", P, 0.95, "dryness from which a storage reports dry"),
            Var("reference_temperature_c", "Real", P, 22.0, "air temperature of the nominal times"),
            Var("reference_humidity", "Real", P, 0.5, "relative humidity (0..1) of the nominal times"),
            Var("fixed_step_s", "Real", P, 1.0, "the fixed integration step inside a communication step"),
            Var(
                "storage[{i}].start_dryness",
                "Real",
                P,
                0.0,
                "dryness of the coat on the shoe when this instance starts (a restarted plant's; the storage's "
                "coat is then given as a start input)",
                STORAGES,
            ),
            Var("air_temperature_c", "Real", I, 22.0, "air temperature at the storages"),
            Var("air_humidity", "Real", I, 0.5, "relative humidity at the storages (0..1)"),
            Var("rate_factor", "Real", O, None, "drying speed relative to the reference air"),
            Var("storage[{i}].dryness", "Real", O, None, "0 wet .. 1 dry", STORAGES),
            Var("storage[{i}].coat", "Integer", I, 0, "0 empty, 1 cream, 2 solvent", STORAGES),
            Var("storage[{i}].applications", "Integer", I, 0, "a change means a fresh wet coat", STORAGES),
            Var("storage[{i}].dry", "Boolean", O, None, "dryness >= dry_threshold", STORAGES),
        ),
        work=STORAGES,
        stop_time=1200.0,
    ),
)


def _start(v: Var) -> str:
    if v.start is None:
        return ""
    if v.type == "Boolean":
        return f' start="{"true" if v.start else "false"}"'
    if v.type == "Integer":
        return f' start="{int(v.start)}"'
    return f' start="{float(v.start)!r}"'


def model_description(u: Unit) -> str:
    """The FMI 2.0 co-simulation modelDescription.xml of a unit."""
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<!-- Generated by fmus/describe.py from its tables; edit those and rerun it. -->",
        '<fmiModelDescription fmiVersion="2.0"',
        f"  modelName={quoteattr(u.name)}",
        f'  guid="{u.guid()}"',
        f"  description={quoteattr(u.description)}",
        '  generationTool="finishing-cell fmus/describe.py"',
        '  variableNamingConvention="structured"',
        '  numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{u.identifier}" canHandleVariableCommunicationStepSize="true"'
        ' canGetAndSetFMUstate="true" canSerializeFMUstate="true"'
        ' canNotUseMemoryManagementFunctions="false">',
        "    <SourceFiles>",
        '      <File name="cosim.c"/>',
        '      <File name="model.c"/>',
        "    </SourceFiles>",
        "  </CoSimulation>",
        f'  <DefaultExperiment startTime="0.0" stopTime="{u.stop_time!r}" stepSize="0.1"/>',
        "  <ModelVariables>",
    ]
    outputs = []
    for vr, (name, v) in enumerate(u.flat()):
        index = vr + 1
        if v.causality == P:
            attrs = 'causality="parameter" variability="fixed" initial="exact"'
        elif v.causality == I:
            attrs = f'causality="input" variability="{"continuous" if v.type == "Real" else "discrete"}"'
        else:
            attrs = f'causality="output" variability="{"continuous" if v.type == "Real" else "discrete"}"'
            attrs += ' initial="calculated"'
            outputs.append(index)
        lines.append(
            f'    <ScalarVariable name={quoteattr(name)} valueReference="{vr}" {attrs}'
            f" description={quoteattr(v.description)}>"
        )
        lines.append(f"      <{v.type}{_start(v)}/>")
        lines.append("    </ScalarVariable>")
    lines.append("  </ModelVariables>")
    lines.append("  <ModelStructure>")
    lines.append("    <Outputs>")
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines.append("    </Outputs>")
    lines.append("    <InitialUnknowns>")
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines.append("    </InitialUnknowns>")
    lines.append("  </ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


def variables_header(u: Unit) -> str:
    """`variables.h`: counts, value references and start values for the unit's C code."""
    flat = u.flat()
    by_type = {t: [(n, v) for n, v in flat if v.type == t] for t in ("Real", "Integer", "Boolean")}
    nr, ni, nb = (len(by_type[t]) for t in ("Real", "Integer", "Boolean"))
    out = [
        "/* Generated by fmus/describe.py from its tables; edit those and rerun it. */",
        "#ifndef VARIABLES_H",
        "#define VARIABLES_H",
        "",
        f'#define MODEL_NAME "{u.name}"',
        f'#define MODEL_GUID "{u.guid()}"',
        f"#define N_REAL {nr}",
        f"#define N_INTEGER {ni}",
        f"#define N_BOOLEAN {nb}",
        f"#define N_WORK {max(u.work, 1)}",
        "/* value references: Reals 0.., Integers N_REAL.., Booleans N_REAL+N_INTEGER.. */",
        "",
    ]
    prefix = {"Real": "R", "Integer": "I", "Boolean": "B"}
    for t in ("Real", "Integer", "Boolean"):
        seen: set[str] = set()
        for k, (_, v) in enumerate(by_type[t]):
            if v.c_name in seen:
                continue
            seen.add(v.c_name)
            out.append(f"#define {prefix[t]}_{v.c_name} {k}" + (f"  /* [{v.count}] */" if v.count else ""))
    out.append("")
    out.append("/* causality of each variable: 'p' parameter, 'i' input, 'o' output */")
    for t in ("Real", "Integer", "Boolean"):
        caus = "".join(v.causality[0] for _, v in by_type[t])
        out.append(f'#define {prefix[t]}_CAUSALITY "{caus}"')
    out.append("")

    def starts(t: str) -> str:
        vals = []
        for _, v in by_type[t]:
            s = v.start if v.start is not None else 0
            vals.append(repr(float(s)) if t == "Real" else str(int(s)))
        return ", ".join(vals) if vals else "0"

    out.append(f"#define R_START {{ {starts('Real')} }}")
    out.append(f"#define I_START {{ {starts('Integer')} }}")
    out.append(f"#define B_START {{ {starts('Boolean')} }}")
    out += ["", "#endif", ""]
    return "\n".join(out)


def outputs_for(u: Unit) -> dict[Path, str]:
    d = HERE / u.name
    return {
        d / "modelDescription.xml": model_description(u),
        d / "sources" / "variables.h": variables_header(u),
    }


def main(argv: list[str] | None = None) -> int:
    """Write every unit's interface files; `--check` only reports stale ones (exit 1)."""
    check = "--check" in (argv if argv is not None else sys.argv[1:])
    stale = []
    for u in UNITS:
        for path, text in outputs_for(u).items():
            if not path.exists() or path.read_text() != text:
                stale.append(path)
                if not check:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    path.write_text(text)
    for p in stale:
        print(("stale: " if check else "wrote: ") + str(p.relative_to(HERE.parent)))
    return 1 if check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
