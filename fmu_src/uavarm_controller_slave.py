"""UAVARMController: the end-effector controller as an FMI 2.0 co-simulation slave.

A thin adapter of ``uavarm_core.controller.Controller``. The outputs are direct feedthrough:
whenever they are read they are ``Controller.output`` of the inputs set at that moment (cached
on the inputs and the controller state), also before the first step. ``do_step(t, h)`` moves
the controller's internal states (filters, integrators) over the step with the inputs held at
``t``.

Inputs the controller cannot act on (non-finite, or an EE reference too close to the ZYX Euler
singularity) never make a getter fail or return NaN: the outputs keep their last valid values
(the hover command of the model copy before any) and a warning is logged; ``do_step`` then
returns False (fmi2Discard) naming the input, with the state unchanged.
"""
import copy

import uavarm_boot

if getattr(uavarm_boot, "BOOT_API", 0) < 2:
    raise ImportError(f"uavarm_boot at {uavarm_boot.__file__} is too old (BOOT_API < 2)")
boot = uavarm_boot.load_bundled(__file__, "uavarm_boot")  # this FMU's own copy
core = boot.load_bundled(__file__, "uavarm_core", submodules=("fmi_support", "closed_loop", "controller"))
fmi = core.fmi_support


class UAVARMController(boot.CoreSlave):
    """The controller FMU; variables from ``fmi_support.controller_spec()``."""

    def __init__(self, **kwargs):
        super().__init__(spec=fmi.controller_spec(), params_factory=core.controller.ControllerParams,
                         core=core, **kwargs)
        self._ctrl = None          # Controller once initialized
        self._ctrl_params = None   # the parameter values it was built with
        self._provisional = None   # (values, Controller or None) for initialization mode
        self._y = None             # output values (spec order) for the current inputs and state
        self._last_valid = None    # the last outputs the law produced, {name: value}
        self._t = 0.0              # current communication point
        self._mr = None            # (Measurement, Reference) of the current inputs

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
            except Exception:
                self._provisional = (None, None)
        return self._provisional[0]

    def _meas_ref(self):
        # Built once per input change: both the outputs and the step use them.
        if self._mr is None:
            self._mr = (core.closed_loop.measurement_from_outputs(self._inputs),
                        fmi.reference_from_inputs(self._inputs))
        return self._mr

    # -- hooks -------------------------------------------------------------------------------

    def _invalidate(self):
        self._y = None
        self._mr = None
        if not self._initialized:
            self._provisional = None

    def _initialize(self):
        self._t = self._t0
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
            return held
        when = f"t = {boot.fmt_time(self._t)} s"
        bad = self.non_finite_input()
        if bad is not None:
            self._warning(f"input {bad} = {self._inputs[bad]!r} at {when}: outputs held at their last valid values")
            return held
        try:
            out = ctrl.output(*self._meas_ref())
        except Exception as exc:  # ControllerError, or a law that is not available
            self._warning(f"controller at {when}: {type(exc).__name__}: {exc}; outputs held at their last valid values")
            return held
        self._last_valid = fmi.controller_outputs(out)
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
