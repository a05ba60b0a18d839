"""UAVARMController: the end-effector controller as an FMI 2.0 co-simulation slave.

A thin adapter of ``uavarm_core.controller.Controller``. The outputs are direct feedthrough:
whenever they are read they are ``Controller.output`` of the inputs set at that moment (cached
on the inputs and the controller state), also before the first step. ``do_step(t, h)`` moves
the controller's internal states (filters, integrators) over the step with the inputs held at
``t``.

Inputs the controller cannot act on (non-finite, outside the envelope below, or an EE reference
too close to the ZYX Euler singularity) never make a getter fail or return NaN: the outputs keep
their last valid values (the hover command of the model copy before any), and the getter
returns fmi2Warning with a message naming the input; ``do_step`` then refuses the step with
fmi2Error naming it, and the state is unchanged. No output is ever non-finite: a law whose
result is not finite is treated the same way.

The envelope of the inputs is the plant's validity envelope (``plant.MAX_*``, the measurement
of a state the plant accepts) and, for the reference, the same bounds plus
:data:`MAX_ANGLE`, :data:`MAX_ACCEL` and :data:`MAX_ANGULAR_ACCEL`.
"""
import math

import copy

import numpy as np
import uavarm_boot

if getattr(uavarm_boot, "BOOT_API", 0) < 2:
    raise ImportError(f"uavarm_boot at {uavarm_boot.__file__} is too old (BOOT_API < 2)")
boot = uavarm_boot.load_bundled(__file__, "uavarm_boot")  # this FMU's own copy
core = boot.load_bundled(__file__, "uavarm_core", submodules=("fmi_support", "closed_loop", "controller", "plant"))
fmi = core.fmi_support

# Largest |angle| (rad) taken for a joint or an Euler angle: at 1e4 rad the angle's last bit is
# ~2e-12 rad, beyond it sines and cosines lose the precision the law needs.
MAX_ANGLE = 1.0e4
# Largest |reference acceleration| component (m/s2), about 100 g: far beyond what the vehicle can follow.
MAX_ACCEL = 1.0e3
# Largest |reference angular acceleration| component (rad/s2).
MAX_ANGULAR_ACCEL = 1.0e5


def input_envelope():
    """``{input name: (bound, unit, what)}`` of the controller's inputs (quat.* is checked by
    the law itself: it must be a unit quaternion, or all zero)."""
    plant = core.plant
    env = {}
    for k in "xyz":
        env[f"p.{k}"] = (plant.MAX_DISTANCE, "m", "plant.MAX_DISTANCE")
        env[f"v.{k}"] = (plant.MAX_SPEED, "m/s", "plant.MAX_SPEED")
        env[f"omega.{k}"] = (plant.MAX_BODY_RATE, "rad/s", "plant.MAX_BODY_RATE")
        env[f"ref.p.{k}"] = (plant.MAX_DISTANCE, "m", "plant.MAX_DISTANCE")
        env[f"ref.v.{k}"] = (plant.MAX_SPEED, "m/s", "plant.MAX_SPEED")
        env[f"ref.a.{k}"] = (MAX_ACCEL, "m/s2", "uavarm_controller_slave.MAX_ACCEL")
    for k in ("phi", "theta", "psi"):
        env[f"ref.euler.{k}"] = (MAX_ANGLE, "rad", "uavarm_controller_slave.MAX_ANGLE")
        env[f"ref.euler_rate.{k}"] = (plant.MAX_BODY_RATE, "rad/s", "plant.MAX_BODY_RATE")
        env[f"ref.euler_acc.{k}"] = (MAX_ANGULAR_ACCEL, "rad/s2", "uavarm_controller_slave.MAX_ANGULAR_ACCEL")
    for j in ("1", "2"):
        env[f"q{j}"] = (MAX_ANGLE, "rad", "uavarm_controller_slave.MAX_ANGLE")
        env[f"dq{j}"] = (plant.MAX_JOINT_RATE, "rad/s", "plant.MAX_JOINT_RATE")
    return env


class UAVARMController(boot.CoreSlave):
    """The controller FMU; variables from ``fmi_support.controller_spec()``."""

    def __init__(self, **kwargs):
        super().__init__(spec=fmi.controller_spec(), params_factory=core.controller.ControllerParams,
                         core=core, **kwargs)
        self._ctrl = None          # Controller once initialized
        self._ctrl_params = None   # the parameter values it was built with
        self._provisional = None   # (Controller, its parameter values) or (None, why) for initialization mode
        self._y = None             # output values (spec order) for the current inputs and state
        self._last_valid = None    # the last outputs the law produced, {name: value}
        self._t = 0.0              # current communication point
        self._envelope = {n: b for n, b in input_envelope().items() if n in self._inputs}

    def _build_controller(self):
        values = self.param_values()
        return core.controller.Controller(copy.deepcopy(self.params)), values

    def _controller_now(self):
        """The controller that answers the getters: a provisional one before initialization."""
        if self._initialized:
            return self._ctrl
        if self._provisional is None:
            try:
                self._provisional = self._build_controller()
            except Exception as exc:  # the reason goes into the getters' warning
                self._provisional = (None, f"{type(exc).__name__}: {exc}")
        return self._provisional[0]

    def _meas_ref(self):
        return (core.closed_loop.measurement_from_outputs(self._inputs),
                fmi.reference_from_inputs(self._inputs))

    # -- hooks -------------------------------------------------------------------------------

    def _invalidate(self):
        self._y = None
        if not self._initialized:
            self._provisional = None

    def _initialize(self):
        self._t = self._t0
        # The controller built for the initialization-mode outputs, if the parameters are the
        # same (building one compiles the model terms it uses).
        if self._provisional is not None and self._provisional[0] is not None \
                and self._provisional[1] == self.param_values():
            self._ctrl, self._ctrl_params = self._provisional
        else:
            self._ctrl, self._ctrl_params = self._build_controller()
        self._provisional = None
        self._y = None
        # Compute the outputs now: a mode that cannot run or a singular reference is then
        # reported at initialization already.
        self._output_values()

    def _outputs(self):
        """``{name: value}`` of the outputs for the current inputs and state (uncached)."""
        ctrl = self._controller_now()
        held = self._last_valid or fmi.controller_fallback_outputs(ctrl)
        if ctrl is None:
            why = self._failure or (self._provisional[1] if self._provisional else "no controller")
            self._warning(f"{self.modelName}: no control law to evaluate ({why}); outputs held at "
                          f"{'their last valid values' if self._last_valid else 'the fallback command'}")
            return held
        when = f"t = {boot.fmt_time(self._t)} s"
        problem = self.input_problem(self._t)
        if problem is not None:
            self._warning(f"{problem}; outputs held at their last valid values")
            return held
        try:
            with np.errstate(all="ignore"):
                out = fmi.controller_outputs(ctrl.output(*self._meas_ref()))
        except Exception as exc:  # ControllerError, or a law that is not available
            self._warning(f"controller at {when}: {type(exc).__name__}: {exc}; outputs held at their last valid values")
            return held
        bad = next((n for n, v in out.items() if not math.isfinite(v)), None)
        if bad is not None:
            self._warning(f"controller at {when}: the law gave {bad} = {out[bad]!r}; outputs held at their "
                          "last valid values")
            return held
        self._last_valid = out
        return self._last_valid

    def _output_values(self):
        if self._y is None:
            y = self._outputs()
            self._y = [float(y[n]) for n in self._output_names]
        return self._y

    def _step(self, t, h):
        try:
            self._ctrl.advance(*self._meas_ref(), h)
        except Exception as exc:  # ControllerError, or a law that is not available
            why = str(exc) if isinstance(exc, core.controller.ControllerError) else f"{type(exc).__name__}: {exc}"
            self._error(f"step at t = {boot.fmt_time(t)} s refused: {why}; state unchanged")
            return False
        self._t = t + h
        self._y = None
        return True

    def _capture(self):
        return {
            "controller": None if self._ctrl is None else self._ctrl.get_state(),
            "last_valid": self._last_valid,
            "t": self._t,
        }

    def _restore(self, state):
        self._t = float(state["t"])
        self._last_valid = state["last_valid"]
        self._provisional = None
        self._y = None
        if state["controller"] is None:
            self._ctrl, self._ctrl_params = None, None
            return
        if self._ctrl is None or self._ctrl_params != self.param_values():
            self._ctrl, self._ctrl_params = self._build_controller()
        self._ctrl.set_state(state["controller"])
