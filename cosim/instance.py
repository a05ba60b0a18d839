"""One FMU2Slave with its own logger, FMI calls that fail with a named error, safe release.

The master and the step checker both drive FMUs this way: each instance keeps its log lines
(FMPy's shared logger proxy would send every instance's messages to the last one created), a
failing call raises a :class:`MasterError` that carries the instance's recent log, and
releasing is idempotent and never raises.
"""
from __future__ import annotations

import sys
from collections import deque

from fmpy.fmi1 import FMICallException, calloc, free
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")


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
