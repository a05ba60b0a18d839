"""One FMU instance (FMPy's FMU2Slave or FMU3Slave) with its own logger, FMI calls that fail
with a named error, safe release.

The master, the step checker and the scenario set-up all drive FMUs this way: each instance
keeps its log lines (FMPy's shared logger proxy would send every instance's messages to the
last one created), a failing call raises a :class:`MasterError` that carries the instance's
recent log, and releasing is idempotent and never raises.

:func:`open_slave` picks the class from the modelDescription's ``fmiVersion``:
:class:`LoggedSlave` (FMI 2.0) or :class:`LoggedSlave3` (FMI 3.0 co-simulation). Both offer
the same version-neutral calls (``setup``, ``enter_initialization``, ``set_values``,
``get_reals``, ``do_step`` ...) and, for hot loops, the raw ``get_real_fn``/``set_real_fn``/
``do_step_fn`` with the FMI 2.0 argument lists ``(c, vr, n, values)`` and
``(c, t, h, flag)``, so one stepping loop drives both.
"""
from __future__ import annotations

import sys
from collections import deque

from ctypes import addressof, c_bool, c_double, c_int, c_size_t, c_void_p

from fmpy.fmi1 import FMICallException, calloc, free
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")
# The floating-point type the master connects and records, by FMI version.
REAL_TYPES = ("Real", "Float64")


def is_real(v) -> bool:
    """A scalar FMI 2.0 Real or FMI 3.0 Float64 (the master's connectable type)."""
    return v.type in REAL_TYPES and not getattr(v, "dimensions", None)


def fmi_major(md) -> int:
    """2 or 3 from ``md.fmiVersion`` ("2.0", "3.0"); 1 for anything else."""
    version = str(md.fmiVersion or "")
    return 3 if version.startswith("3.") else 2 if version.startswith("2.") else 1


def open_slave(md, unzip: str, name: str, **kwargs):
    """:class:`LoggedSlave` for an FMI 2.0, :class:`LoggedSlave3` for an FMI 3.0 FMU."""
    return (LoggedSlave3 if fmi_major(md) == 3 else LoggedSlave)(md, unzip, name, **kwargs)


class MasterError(RuntimeError):
    """An FMI call failed during a run.

    Attributes
    ----------
    fmu, call : str
        Instance name and FMI function.
    time : float
        Communication point at which it failed [s].
    status : int or None
    log : list of str
        The FMU's last log lines.
    """

    def __init__(self, fmu: str, call: str, time: float, status, log, detail: str = ""):
        self.fmu, self.call, self.time, self.status, self.log = fmu, call, time, status, list(log)
        label = STATUS_LABELS[status] if isinstance(status, int) and 0 <= status < 6 else status
        msg = f"{fmu}: {call} failed at t = {time:.6g} s"
        if status is not None:
            msg += f" (status {label})"
        if detail:
            msg += f": {detail}"
        if self.log:
            msg += "\n  FMU log:\n" + "\n".join(f"    {line}" for line in self.log[-10:])
        super().__init__(msg)


class LoggedSlave:
    """An FMI 2.0 co-simulation instance of an extracted FMU.

    Parameters
    ----------
    md : fmpy ModelDescription
    unzip : str
        The extracted FMU's folder.
    name : str
        How errors name the FMU.
    instance_name : str, optional
        The FMI instance name (default ``name``).
    error : type
        :class:`MasterError` or a subclass, raised by :meth:`call` and :meth:`instantiate`.
    detail : str
        Appended to every error message (e.g. the communication step under test).
    echo : bool
        Also print log messages to stderr as they arrive.
    """

    def __init__(self, md, unzip: str, name: str, instance_name: str | None = None,
                 error: type = MasterError, detail: str = "", echo: bool = False):
        self.md, self.name, self.error, self.detail, self.echo = md, name, error, detail, echo
        self.log: deque = deque(maxlen=200)
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                             modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName=instance_name or name)
        self.instantiated = False
        self.initialized = False
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(self._logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._callbacks = cb  # kept alive as long as the instance

    def _logger(self, env, instance_name, status, category, message):
        text = message.decode("utf-8", "replace") if message else ""
        text = text.replace("%%", "%")  # pythonfmu hands messages over as printf formats
        label = STATUS_LABELS[status] if 0 <= status < 6 else str(status)
        cat = category.decode("utf-8", "replace") if category else ""
        self.log.append(f"[{label}] {cat + ': ' if cat else ''}{text}")
        if self.echo:
            print(f"{self.name} {self.log[-1]}", file=sys.stderr)

    def _raise(self, call: str, t: float, status, detail: str):
        detail = "; ".join(d for d in (detail, self.detail) if d)
        raise self.error(self.name, call, t, status, self.log, detail) from None

    def instantiate(self, t0: float) -> None:
        try:
            # loggingOn: pythonfmu forwards no message at all without it.
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception as exc:  # FMPy raises a plain Exception when fmi2Instantiate returns NULL
            self._raise("fmi2Instantiate", t0, None, str(exc))
        self.instantiated = True

    def call(self, call: str, t: float, fn, *args, **kwargs):
        """``fn(*args, **kwargs)``; a failing FMI call raises ``error`` with the FMU's log."""
        try:
            return fn(*args, **kwargs)
        except FMICallException as exc:
            self.failed(exc, call, t)

    def failed(self, exc: FMICallException, call: str, t: float):
        """Raise ``error`` for the failed FMI call ``exc`` at ``t``, with the FMU's log.

        For hot loops that call FMPy's low-level functions in their own ``try``.
        """
        self._flush_log()
        self._raise(exc.function or call, t, exc.status, "")

    # -------------------------------------------------- version-neutral calls (FMI 2.0 here)
    fmi = 2
    real_type = "Real"
    GET_REAL, SET_REAL, DO_STEP = "fmi2GetReal", "fmi2SetReal", "fmi2DoStep"

    def setup(self, t0: float, stop_time=None) -> None:
        """``fmi2SetupExperiment`` (FMI 3.0 passes these to enterInitializationMode)."""
        self.call("fmi2SetupExperiment", t0, self.fmu.setupExperiment, startTime=t0, stopTime=stop_time)

    def enter_initialization(self, t0: float) -> None:
        self.call("fmi2EnterInitializationMode", t0, self.fmu.enterInitializationMode)

    def exit_initialization(self, t0: float) -> None:
        self.call("fmi2ExitInitializationMode", t0, self.fmu.exitInitializationMode)
        self.initialized = True

    def setter(self, var_type: str):
        """``(FMI function name, FMPy setter)`` of a variable type."""
        kind = "Integer" if var_type == "Enumeration" else var_type
        return f"fmi2Set{kind}", getattr(self.fmu, f"set{kind}")

    def set_values(self, variables, values, t: float) -> None:
        """Set variables of any type, one batched call per type."""
        by_type: dict = {}
        for v, value in zip(variables, values):
            vrs, vals = by_type.setdefault(v.type, ([], []))
            vrs.append(v.valueReference)
            vals.append(value)
        for kind, (vrs, vals) in by_type.items():
            call, fn = self.setter(kind)
            self.call(call, t, fn, vrs, vals)

    def getter(self, var_type: str):
        """``(FMI function name, FMPy getter)`` of a variable type."""
        kind = "Integer" if var_type == "Enumeration" else var_type
        return f"fmi2Get{kind}", getattr(self.fmu, f"get{kind}")

    def get_reals(self, vrs, t: float) -> list:
        return self.call(self.GET_REAL, t, self.fmu.getReal, vrs)

    def set_reals(self, vrs, values, t: float) -> None:
        self.call(self.SET_REAL, t, self.fmu.setReal, vrs, values)

    def do_step(self, t: float, h: float) -> None:
        self.call(self.DO_STEP, t, self.fmu.doStep, t, h)

    def reset(self, t0: float) -> None:
        """Terminate (if initialized) and reset: the instance is as new."""
        if self.initialized:
            self.call("fmi2Terminate", t0, self.fmu.terminate)
        self.initialized = False
        self.call("fmi2Reset", t0, self.fmu.reset)

    # The hot loop's functions, as for FMI 3 (LoggedSlave3): called without argtypes on ctypes
    # objects made once (the instance, the sizes, fmi2True), so that ctypes converts nothing
    # but the two times, where FMPy's wrappers add a Python frame and POINTER(...) argtypes to
    # every call. ``c`` is ignored: the instance is the c_void_p of
    # instantiation; vr and values must be ctypes arrays of fmi2ValueReference and fmi2Real.
    def _raw_function(self, name: str):
        fn = self.fmu.dll[name]  # a function object of our own: FMPy's keeps its argtypes
        fn.argtypes, fn.restype = None, c_int
        return fn, c_void_p(self.fmu.component)

    def _values_call(self, name: str):
        """``name(c, vr, n, values)`` (fmi2GetReal, fmi2SetReal), raising FMICallException above
        fmi2Warning."""
        (raw, inst), size = self._raw_function(name), _Sizes()

        def call(c, vr, n, values):
            status = raw(inst, vr, size[n], values)
            if status > 1:
                raise FMICallException(name, status)
        return call

    @property
    def get_real_fn(self):
        """``fmi2GetReal(c, vr, n, values)``, raising FMICallException above fmi2Warning."""
        return self._values_call("fmi2GetReal")

    @property
    def set_real_fn(self):
        return self._values_call("fmi2SetReal")

    @property
    def do_step_fn(self):
        """``fmi2DoStep(c, t, h, noSetFMUStatePriorToCurrentPoint)`` (always with
        ``noSetFMUStatePriorToCurrentPoint = fmi2True``)."""
        raw, inst = self._raw_function("fmi2DoStep")

        def do_step(c, t, h, no_set_prior):
            status = raw(inst, c_double(t), c_double(h), _FMI2_TRUE)
            if status > 1:
                raise FMICallException("fmi2DoStep", status)
        return do_step

    def _flush_log(self) -> None:
        # pythonfmu forwards an instance's messages when a later call returns.
        real = next((v for v in self.md.modelVariables if v.type == "Real"), None)
        if real is not None:
            try:
                self.fmu.getReal([real.valueReference])
            except Exception:
                pass

    def release(self) -> None:
        """Terminate (if initialized) and free the instance; safe to call more than once."""
        if not self.instantiated:
            return
        try:
            if self.initialized:
                self.fmu.terminate()
        except Exception:
            pass
        try:
            self.fmu.freeInstance()
        except Exception:
            pass
        self.instantiated = self.initialized = False


class _Sizes(dict):
    """``c_size_t(n)`` by ``n``, each made once."""

    def __missing__(self, n):
        self[n] = c_size_t(n)
        return self[n]


_TRUE = c_bool(True)
_FMI2_TRUE = c_int(1)


class LoggedSlave3(LoggedSlave):
    """An FMI 3.0 co-simulation instance of an extracted FMU (FMPy's ``FMU3Slave``).

    The same interface as :class:`LoggedSlave`. Instantiated without event mode and without
    early return (``eventModeUsed = earlyReturnAllowed = fmi3False``), so ``fmi3DoStep``
    always reaches the next communication point or fails. ``setup`` keeps start and stop
    time for ``fmi3EnterInitializationMode``, which takes them in FMI 3.0. A step after
    which the FMU sets ``terminateSimulation`` raises the error (the FMU wants no more steps).
    """

    fmi = 3
    real_type = "Float64"
    GET_REAL, SET_REAL, DO_STEP = "fmi3GetFloat64", "fmi3SetFloat64", "fmi3DoStep"

    def __init__(self, md, unzip: str, name: str, instance_name: str | None = None,
                 error: type = MasterError, detail: str = "", echo: bool = False):
        from fmpy.fmi3 import FMU3Slave, fmi3Boolean, fmi3Float64

        self.md, self.name, self.error, self.detail, self.echo = md, name, error, detail, echo
        self.log: deque = deque(maxlen=200)
        self.fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzip,
                             modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName=instance_name or name)
        self.instantiated = False
        self.initialized = False
        self._start, self._stop = 0.0, None
        # fmi3DoStep's out-arguments, allocated once and passed by address.
        self._event, self._terminate, self._early = fmi3Boolean(), fmi3Boolean(), fmi3Boolean()
        self._last = fmi3Float64()
        self._out = tuple(c_void_p(addressof(x)) for x in (self._event, self._terminate, self._early, self._last))
        self._raw = {}

    def _logger3(self, env, status, category, message):
        self._logger(env, None, status, category, message)

    def instantiate(self, t0: float) -> None:
        try:
            self.fmu.instantiate(loggingOn=True, logMessage=self._logger3,
                                 eventModeUsed=False, earlyReturnAllowed=False)
        except Exception as exc:  # FMPy raises a plain Exception when fmi3InstantiateCoSimulation returns NULL
            self._raise("fmi3InstantiateCoSimulation", t0, None, str(exc))
        self.instantiated = True
        # The hot loop's functions, called without argtypes on ctypes objects made once (the
        # instance, the out-arguments' addresses, the sizes): ctypes then converts nothing but
        # the two times, where FMPy's POINTER(...) argtypes and byref() of the four
        # out-arguments cost about 3 us a step.
        dll = self.fmu.dll
        self._raw = {}
        for name in ("fmi3GetFloat64", "fmi3SetFloat64", "fmi3DoStep"):
            fn = dll[name]  # a function object of our own: FMPy's keeps its argtypes
            fn.argtypes, fn.restype = None, c_int
            self._raw[name] = fn
        self._c = c_void_p(self.fmu.component)

    def setup(self, t0: float, stop_time=None) -> None:
        self._start, self._stop = t0, stop_time

    def enter_initialization(self, t0: float) -> None:
        self.call("fmi3EnterInitializationMode", t0, self.fmu.enterInitializationMode,
                  startTime=self._start, stopTime=self._stop)

    def exit_initialization(self, t0: float) -> None:
        self.call("fmi3ExitInitializationMode", t0, self.fmu.exitInitializationMode)
        self.initialized = True

    def setter(self, var_type: str):
        # FMI 3.0 enumerations are Int64 values.
        kind = "Int64" if var_type == "Enumeration" else var_type
        return f"fmi3Set{kind}", getattr(self.fmu, f"set{kind}")

    def get_reals(self, vrs, t: float) -> list:
        return self.call(self.GET_REAL, t, self.fmu.getFloat64, vrs)

    def set_reals(self, vrs, values, t: float) -> None:
        self.call(self.SET_REAL, t, self.fmu.setFloat64, vrs, values)

    def do_step(self, t: float, h: float) -> None:
        try:
            self.do_step_fn(self.fmu.component, t, h, True)
        except FMICallException as exc:
            self.failed(exc, self.DO_STEP, t)

    def getter(self, var_type: str):
        """``(FMI function name, FMPy getter)`` of a variable type."""
        kind = "Int64" if var_type == "Enumeration" else var_type
        return f"fmi3Get{kind}", getattr(self.fmu, f"get{kind}")

    def reset(self, t0: float) -> None:
        if self.initialized:
            self.call("fmi3Terminate", t0, self.fmu.terminate)
        self.initialized = False
        self.call("fmi3Reset", t0, self.fmu.reset)

    # The raw functions take FMI 2.0's argument lists; ``c`` is ignored (the instance is
    # passed as the c_void_p made at instantiation), vr and values must be ctypes arrays of
    # fmi3ValueReference and fmi3Float64.
    @property
    def get_real_fn(self):
        """``(c, vr, n, values)``: ``fmi3GetFloat64`` with ``nValues = n`` (scalars)."""
        raw, inst, size = self._raw["fmi3GetFloat64"], self._c, _Sizes()

        def get(c, vr, n, values):
            status = raw(inst, vr, size[n], values, size[n])
            if status > 1:
                raise FMICallException("fmi3GetFloat64", status)
        return get

    @property
    def set_real_fn(self):
        raw, inst, size = self._raw["fmi3SetFloat64"], self._c, _Sizes()

        def set_(c, vr, n, values):
            status = raw(inst, vr, size[n], values, size[n])
            if status > 1:
                raise FMICallException("fmi3SetFloat64", status)
        return set_

    @property
    def do_step_fn(self):
        """``(c, t, h, noSetFMUStatePriorToCurrentPoint)``: ``fmi3DoStep`` (always with
        ``noSetFMUStatePriorToCurrentPoint = fmi3True``); a step after which the FMU asks
        to terminate raises ``error``."""
        raw, inst, terminate = self._raw["fmi3DoStep"], self._c, self._terminate
        o1, o2, o3, o4 = self._out

        def do_step(c, t, h, no_set_prior):
            status = raw(inst, c_double(t), c_double(h), _TRUE, o1, o2, o3, o4)
            if status > 1:
                raise FMICallException("fmi3DoStep", status)
            if terminate.value:
                # The step itself succeeded; the FMU wants no more. The run ends at t.
                self._raise("fmi3DoStep", t, None,
                            f"the FMU set terminateSimulation in the step to t = {self._last.value:.6g} s, "
                            "so the run ends here")
        return do_step

    def _flush_log(self) -> None:
        pass  # an FMI 3.0 FMU in C logs from inside the call that fails
