"""UAVARMPlant: the flying arm as an FMI 2.0 co-simulation slave (docs/model.md, "FMU interfaces").

A thin adapter of ``uavarm_core.plant.PlantModel``: inputs are held over a communication step,
the core integrates on sub-steps of at most ``solver.h_max`` landing on the communication point,
and the outputs are the core's outputs at that point. Outputs depend on the state only.

The step and the outputs run as generated kernels (``uavarm_core.plant``). A built FMU ships
them in ``resources/kernels/`` (compiled for linux64, plus their Python as the fallback), so
that instantiation neither traces nor compiles; a parameter set of another chain structure (a
zero of the default chain made nonzero) makes the plant trace its kernels again, with a warning
in the log. From the source tree (no ``kernels`` folder) the kernels are traced once per process.

Errors never leave the slave (see ``uavarm_boot``): a non-finite input or a state that leaves
the model's validity makes ``do_step`` return False (fmi2Discard) with the state unchanged; an
impossible parameter is logged at exitInitializationMode and every step is refused.
"""
import copy
from pathlib import Path

import uavarm_boot

if getattr(uavarm_boot, "BOOT_API", 0) < 2:
    raise ImportError(f"uavarm_boot at {uavarm_boot.__file__} is too old (BOOT_API < 2)")
boot = uavarm_boot.load_bundled(__file__, "uavarm_boot")  # this FMU's own copy
core = boot.load_bundled(__file__, "uavarm_core", submodules=("codegen", "fmi_support", "params", "plant"))

fmi = core.fmi_support

KERNEL_BUNDLE = "plant"
_NAN = float("nan")


def shipped_kernels(resources):
    """``(library, note)``: the plant kernels shipped in ``<resources>/kernels`` (None without
    them) and why they cannot be used (empty if they can).

    The folder is this instance's: a host may have unpacked the same FMU before, loaded these
    modules from there and deleted that folder since (FMPy's ``simulate_fmu`` does).
    """
    folder = Path(resources) / "kernels"
    if not (folder / f"{KERNEL_BUNDLE}.json").is_file():
        return None, ""
    try:
        return core.codegen.load_bundle(folder, KERNEL_BUNDLE), ""
    except core.codegen.CodegenError as exc:
        return None, f"the shipped plant kernels cannot be used ({exc}); traced again"


class UAVARMPlant(boot.CoreSlave):
    """The plant FMU; variables from ``fmi_support.plant_spec()``."""

    def __init__(self, **kwargs):
        super().__init__(spec=fmi.plant_spec(), params_factory=core.params.PlantParams, core=core, **kwargs)
        self._model = None         # PlantModel once initialized
        self._model_params = None  # the parameter values it was built with
        self._y = None             # output values (spec order) at the current communication point

    def _build_model(self, report=False):
        values = self.param_values()
        kernels, note = shipped_kernels(self.resources or Path(__file__).resolve().parent)
        model = core.plant.PlantModel(copy.deepcopy(self.params), kernels=kernels)
        model.t = self._t0  # the core counts time only for its messages
        if report:
            if kernels is not None and model.kernel_origin != "given":
                note = (f"the shipped plant kernels do not fit these parameters "
                        f"({model.kernel_note}); traced again")
            if note:
                self._warning(note)
        return model, values

    # -- hooks -------------------------------------------------------------------------------

    def _invalidate(self):
        if not self._initialized:
            self._y = None  # parameters changed: initial outputs to recompute

    @staticmethod
    def _vector(model):
        return model.output_vector()

    def _initialize(self):
        self._model, self._model_params = self._build_model(report=True)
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
