"""UAVARMPlant: the flying arm as an FMI 2.0 co-simulation slave (MODEL.md section 5).

A thin adapter of ``uavarm_core.plant.PlantModel``: inputs are held over a communication step,
the core integrates on sub-steps of at most ``solver.h_max`` landing on the communication point,
and the outputs are the core's outputs at that point. Outputs depend on the state only.

Errors never leave the slave (see ``uavarm_boot``): a non-finite input or a state that leaves
the model's validity makes ``do_step`` return False (fmi2Discard) with the state unchanged; an
impossible parameter is logged at exitInitializationMode and every step is refused.
"""
import copy

import uavarm_boot

if getattr(uavarm_boot, "BOOT_API", 0) < 2:
    raise ImportError(f"uavarm_boot at {uavarm_boot.__file__} is too old (BOOT_API < 2)")
boot = uavarm_boot.load_bundled(__file__, "uavarm_boot")  # this FMU's own copy
core = boot.load_bundled(__file__, "uavarm_core", submodules=("fmi_support", "params", "plant"))
fmi = core.fmi_support

_NAN = float("nan")


class UAVARMPlant(boot.CoreSlave):
    """The plant FMU; variables from ``fmi_support.plant_spec()``."""

    def __init__(self, **kwargs):
        super().__init__(spec=fmi.plant_spec(), params_factory=core.params.PlantParams, core=core, **kwargs)
        self._model = None         # PlantModel once initialized
        self._model_params = None  # the parameter values it was built with
        self._y = None             # output values (spec order) at the current communication point

    def _build_model(self):
        values = self.param_values()
        model = core.plant.PlantModel(copy.deepcopy(self.params))
        model.t = self._t0  # the core counts time only for its messages
        return model, values

    # -- hooks -------------------------------------------------------------------------------

    def _invalidate(self):
        if not self._initialized:
            self._y = None  # parameters changed: initial outputs to recompute

    def _vector(self, model):
        y = model.outputs()
        return [float(y[n]) for n in self._output_names]

    def _initialize(self):
        self._model, self._model_params = self._build_model()
        self._y = self._vector(self._model)

    def _output_values(self):
        if self._y is None:
            if self._model is not None:
                self._y = self._vector(self._model)
            else:
                # Initialization mode (or a failed instance): the initial outputs of the current
                # parameters, NaN if no model can be built from them.
                try:
                    self._y = self._vector(self._build_model()[0])
                except Exception:
                    self._y = [_NAN] * len(self._output_names)
        return self._y

    def _step(self, t, h):
        u, wind, f_ext = fmi.plant_step_inputs(self._inputs)
        try:
            self._model.step(h, u, wind, f_ext)
        except core.plant.PlantError as exc:
            self._error(f"step from t = {boot.fmt_time(t)} s by h = {h!r} s refused: {exc}; state unchanged")
            return False
        self._y = None  # computed when first read
        return True

    def _capture(self):
        return {"plant": None if self._model is None else self._model.get_state()}

    def _restore(self, state):
        if state["plant"] is None:
            self._model, self._model_params, self._y = None, None, None
            return
        if self._model is None or self._model_params != self.param_values():
            self._model, self._model_params = self._build_model()
        self._model.set_state(state["plant"])
        self._y = self._vector(self._model)
