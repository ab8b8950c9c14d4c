"""One FMU instance, run with fmpy: checked, instantiated, stepped, freed.

`check_fmu` refuses an FMU the plant cannot use, before anything is loaded: not a
valid FMU (fmpy's validation), not FMI 2.0 co-simulation, no binary for this machine,
or a variable the plant needs missing or with the wrong causality (the error names
the variable and the FMU). `FmuUnit` is a context manager around fmpy's `FMU2Slave`
that sets variables by name and steps on the caller's clock; `reader` and `writer`
return precompiled accessors for the hot path (one ctypes call a base type).
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType

import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.model_description import ModelDescription

from twin.fmu.build import validate
from twin.fmu.errors import UnitError
from twin.fmu.extracted import ExtractedFmu, extract_fmu

__all__ = ["check_fmu", "FmuUnit", "Value"]

Value = float | int | bool

_CTYPE = {
    "Real": ctypes.c_double,
    "Integer": ctypes.c_int,
    "Enumeration": ctypes.c_int,
    "Boolean": ctypes.c_int,
}


@functools.lru_cache(maxsize=64)
def _description(unit: str, path: str, mtime_ns: int, size: int) -> ModelDescription:
    """Validated once a file version (path, mtime and size key the cache)."""
    validate(unit, Path(path))
    try:
        return fmpy.read_model_description(path)
    except Exception as e:  # fmpy raises plain exceptions for unreadable archives
        raise UnitError(unit, path, f"cannot read its modelDescription.xml: {e}") from None


def check_fmu(unit: str, path: Path | str, required: Iterable[tuple[str, str]] = ()) -> ModelDescription:
    """The FMU's model description, after refusing anything the plant cannot run.

    `required` holds (variable name, causality) pairs, causality "input", "output" or
    "parameter"; a missing one raises UnitError with `missing` set to its name.
    """
    path = Path(path)
    if not path.is_file():
        raise UnitError(unit, path, "file not found")
    st = path.stat()
    md = _description(unit, str(path.resolve()), st.st_mtime_ns, st.st_size)
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        kinds = [k for k in ("modelExchange", "coSimulation") if getattr(md, k, None)]
        raise UnitError(
            unit, path, f"needs FMI 2.0 co-simulation; it is FMI {md.fmiVersion} {', '.join(kinds)}"
        )
    platforms = fmpy.supported_platforms(str(path))
    if fmpy.platform not in platforms:
        raise UnitError(
            unit, path, f"has no binary for {fmpy.platform} (it has {', '.join(platforms) or 'none'})"
        )
    variables = {v.name: v for v in md.modelVariables}
    for name, causality in required:
        v = variables.get(name)
        if v is None:
            raise UnitError(
                unit, path, f"has no variable {name!r} (the plant needs it as {causality})", missing=name
            )
        if v.causality != causality:
            raise UnitError(
                unit, path, f"variable {name!r} is {v.causality}, the plant needs a {causality}", missing=name
            )
        if v.type not in _CTYPE:
            raise UnitError(
                unit,
                path,
                f"variable {name!r} is a {v.type}; the plant needs a number or boolean",
                missing=name,
            )
    return md


class FmuUnit:
    """An instance of an FMI 2.0 co-simulation FMU on its own time axis (seconds from 0).

    `with FmuUnit(...) as u:` extracts, instantiates, sets `parameters` and start
    `inputs`, initialises; leaving terminates, frees and removes the extracted copy.
    `optional` parameters are set only if the FMU has them.
    """

    def __init__(
        self,
        path: Path | str,
        *,
        unit: str,
        instance: str | None = None,
        required: Iterable[tuple[str, str]] = (),
        parameters: Mapping[str, Value] | None = None,
        inputs: Mapping[str, Value] | None = None,
        optional: Mapping[str, Value] | None = None,
    ) -> None:
        self.unit = unit
        self.instance = instance or unit
        self.path = Path(path)
        self.md = check_fmu(unit, self.path, required)
        self._vars = {v.name: v for v in self.md.modelVariables}
        self._params = dict(parameters or {})
        # parameters set only where the FMU has them (a vendor's may not)
        self._params.update({k: v for k, v in (optional or {}).items() if k in self._vars})
        self._inputs = dict(inputs or {})
        self._slave: FMU2Slave | None = None
        self._extracted: ExtractedFmu | None = None
        self.time_s = 0.0

    # ------------------------------------------------------------- life cycle
    def __enter__(self) -> FmuUnit:
        self.open()
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def open(self) -> None:
        for name in [*self._params, *self._inputs]:
            self._var(name)
        try:
            self._extracted = extract_fmu(self.path, self.instance)
            self._slave = FMU2Slave(
                guid=self.md.guid,
                unzipDirectory=str(self._extracted.folder),
                modelIdentifier=self.md.coSimulation.modelIdentifier,
                instanceName=self.instance,
            )
            self._slave.instantiate()
            self._slave.setupExperiment(startTime=0.0)
            self._slave.enterInitializationMode()
            self.set_many(self._params)
            self.set_many(self._inputs)
            self._slave.exitInitializationMode()
        except FMICallException as e:
            self.close()
            raise UnitError(
                self.unit, self.path, f"refused to initialise ({e}); check its parameters"
            ) from None
        except UnitError:
            self.close()
            raise
        except Exception as e:
            self.close()
            raise UnitError(self.unit, self.path, f"cannot be loaded: {e}") from None
        self.time_s = 0.0

    def close(self) -> None:
        s, self._slave = self._slave, None
        if s is not None:
            try:
                if getattr(s, "component", None):
                    s.terminate()
                    s.freeInstance()
            except Exception:  # the instance is gone either way; freeing must not mask the cause
                pass
        x, self._extracted = self._extracted, None
        if x is not None:
            x.remove()

    # ------------------------------------------------------------- variables
    def _var(self, name: str):  # -> fmpy ScalarVariable
        try:
            return self._vars[name]
        except KeyError:
            raise UnitError(self.unit, self.path, f"has no variable {name!r}", missing=name) from None

    @property
    def slave(self) -> FMU2Slave:
        if self._slave is None:
            raise UnitError(self.unit, self.path, "is not open")
        return self._slave

    def has(self, name: str) -> bool:
        return name in self._vars

    def set(self, name: str, value: Value) -> None:
        self.writer([name])((value,))

    def set_many(self, values: Mapping[str, Value]) -> None:
        if values:
            self.writer(list(values))(tuple(values.values()))

    def get(self, name: str) -> Value:
        return self.reader([name])()[0]

    def _groups(self, names: Sequence[str]) -> list[tuple[str, list[int], list[int]]]:
        groups: dict[str, tuple[list[int], list[int]]] = {}
        for pos, n in enumerate(names):
            v = self._var(n)
            t = "Integer" if v.type == "Enumeration" else v.type
            if t not in _CTYPE:
                raise UnitError(self.unit, self.path, f"variable {n!r} is a {v.type}", missing=n)
            g = groups.setdefault(t, ([], []))
            g[0].append(pos)
            g[1].append(v.valueReference)
        return [(t, pos, vrs) for t, (pos, vrs) in groups.items()]

    def reader(self, names: Sequence[str]) -> Callable[[], list[Value]]:
        """A function returning the present values of `names`, in order (floats, ints, bools)."""
        s, n = self.slave, len(names)
        calls = []
        for t, pos, vrs in self._groups(names):
            vr = (ctypes.c_uint * len(vrs))(*vrs)
            buf = (_CTYPE[t] * len(vrs))()
            fn = {"Real": s.fmi2GetReal, "Integer": s.fmi2GetInteger, "Boolean": s.fmi2GetBoolean}[t]
            calls.append((fn, vr, len(vrs), buf, pos, t == "Boolean"))
        comp = s.component

        def read() -> list[Value]:
            out: list[Value] = [0.0] * n
            try:
                for fn, vr, k, buf, pos, boolean in calls:
                    fn(comp, vr, k, buf)
                    for p, x in zip(pos, buf, strict=True):
                        out[p] = bool(x) if boolean else x
            except FMICallException as e:
                raise UnitError(self.unit, self.path, f"get failed: {e}") from None
            return out

        if len(calls) == 1 and not calls[0][5] and calls[0][4] == list(range(n)):
            fn, vr, k, buf, _, _ = calls[0]

            def read_one_type() -> list[Value]:
                try:
                    fn(comp, vr, k, buf)
                except FMICallException as e:
                    raise UnitError(self.unit, self.path, f"get failed: {e}") from None
                return buf[:]

            return read_one_type
        return read

    def writer(self, names: Sequence[str]) -> Callable[[Sequence[Value]], None]:
        """A function setting `names` to the values it is given, in order."""
        s = self.slave
        calls = []
        for t, pos, vrs in self._groups(names):
            vr = (ctypes.c_uint * len(vrs))(*vrs)
            buf = (_CTYPE[t] * len(vrs))()
            fn = {"Real": s.fmi2SetReal, "Integer": s.fmi2SetInteger, "Boolean": s.fmi2SetBoolean}[t]
            conv = float if t == "Real" else int
            calls.append((fn, vr, len(vrs), buf, pos, conv))
        comp = s.component

        def write(values: Sequence[Value]) -> None:
            try:
                for fn, vr, k, buf, pos, conv in calls:
                    for j, p in enumerate(pos):
                        buf[j] = conv(values[p])
                    fn(comp, vr, k, buf)
            except FMICallException as e:
                raise UnitError(self.unit, self.path, f"set {list(names)} failed: {e}") from None

        return write

    # ------------------------------------------------------------- stepping
    def do_step(self, dt_s: float) -> None:
        """Advance the FMU by `dt_s` seconds with its inputs held."""
        if dt_s <= 0.0:
            return
        try:
            self.slave.fmi2DoStep(self.slave.component, self.time_s, dt_s, 1)
        except FMICallException as e:
            raise UnitError(self.unit, self.path, f"doStep at t={self.time_s:.3f} s failed: {e}") from None
        self.time_s += dt_s

    def advance_to(self, t_s: float) -> None:
        """Catch up to `t_s` in one step (exact for FMUs whose inputs were held meanwhile)."""
        if t_s > self.time_s + 1e-12:
            self.do_step(t_s - self.time_s)
