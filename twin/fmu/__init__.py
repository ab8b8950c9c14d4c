"""The cell's physics as FMI 2.0 co-simulation FMUs, run with fmpy (issue 7).

- `build_all(cell, progress=None) -> {unit: Path}`: our FMUs built from `fmus/` (cached),
  or the vendor FMUs config/fmus.toml names;
- `FmuUnit`: one FMU instance (context manager around fmpy's FMU2Slave);
- `PlantPhysics(cell, units=None)`: the brushing machine's rollers, the cream machine and
  the drying storages, co-simulated on the simulation clock; `retained()` is what it
  keeps across a restart and `PlantPhysics(cell, retained=...)` starts from it
  (`RetainedPlant`, twin.fmu.retained);
- `UnitError` (a `TwinError`): an FMU that is missing, broken or lacks a variable
  (`.missing` names it, `.path` the FMU); `BuildError` when our sources do not build.
"""

from twin.fmu.build import build_all, build_unit, resolve_units, source_hash
from twin.fmu.config import UNIT_NAMES, FmusConfig, UnitConfig, default_cache_dir, default_sources_dir
from twin.fmu.errors import BuildError, PlantCommandError, UnitError
from twin.fmu.plant import DRYING_KINDS, PlantPhysics
from twin.fmu.retained import RetainedPlant
from twin.fmu.unit import FmuUnit, check_fmu

__all__ = [
    "build_all",
    "build_unit",
    "resolve_units",
    "source_hash",
    "UNIT_NAMES",
    "FmusConfig",
    "UnitConfig",
    "default_cache_dir",
    "default_sources_dir",
    "BuildError",
    "PlantCommandError",
    "UnitError",
    "DRYING_KINDS",
    "PlantPhysics",
    "RetainedPlant",
    "FmuUnit",
    "check_fmu",
]
