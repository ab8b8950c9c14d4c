"""The macro-language of technology plans (CONTRACT.md section 4).

    text --syntax.py (lark, grammar.lark)--> statements --builder.py--> Plan
         --checker.py (PlanContext from the cell)--> diagnostics
         --compiler.py--> ShoeWork (robot macro commands, PLC set points, drying)

`model.py` holds a plan's canonical form (its sha256 is `Plan.content_hash`), `formatter.py`
re-prints sources in it (`plan fmt`);
`library.py` loads `config/plans/*.plan`.
"""

from plant_bridge.plans.checker import check, check_plan, load_plan_text
from plant_bridge.plans.compiler import compile_work, module_name, plan_for_model, step_tilt_deg
from plant_bridge.plans.context import (
    PlanContext,
    RollerSpec,
    SpongeSpec,
    SprayGunSpec,
    UpperRule,
)
from plant_bridge.plans.errors import (
    Diagnostic,
    PlanCheckError,
    PlanCompileError,
    PlanConfigError,
    PlanError,
    PlanSyntaxError,
    UnknownPlan,
)
from plant_bridge.plans.formatter import format_plan, format_plans, format_source
from plant_bridge.plans.library import PlanLibrary
from plant_bridge.plans.model import Origin, Plan, Span, Step
from plant_bridge.plans.parser import ParseResult, parse_bytes, parse_file, parse_partial, parse_text
from plant_bridge.plans.syntax import ParseLimits
from plant_bridge.plans.work import (
    Action,
    CreamDose,
    Dry,
    Put,
    RollerSpeed,
    Run,
    ShoeWork,
    Sponge,
    Spray,
    Suction,
    Take,
    WaxFeed,
)

__all__ = [
    "Action",
    "CreamDose",
    "Diagnostic",
    "Dry",
    "Origin",
    "ParseLimits",
    "ParseResult",
    "Plan",
    "PlanCheckError",
    "PlanCompileError",
    "PlanConfigError",
    "PlanContext",
    "PlanError",
    "PlanLibrary",
    "PlanSyntaxError",
    "Put",
    "RollerSpeed",
    "RollerSpec",
    "Run",
    "ShoeWork",
    "Span",
    "Sponge",
    "SpongeSpec",
    "Spray",
    "SprayGunSpec",
    "Step",
    "Suction",
    "Take",
    "UnknownPlan",
    "UpperRule",
    "WaxFeed",
    "check",
    "check_plan",
    "compile_work",
    "format_plan",
    "format_plans",
    "format_source",
    "load_plan_text",
    "module_name",
    "parse_bytes",
    "parse_file",
    "parse_partial",
    "parse_text",
    "plan_for_model",
    "step_tilt_deg",
]
