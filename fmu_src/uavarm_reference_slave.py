"""UAVARMReference: a scenario's EE reference, wind and external force as an FMI 2.0 slave.

A thin adapter of ``uavarm_core.reference.ReferenceGenerator``. The outputs at a communication
point are ``sample_vector(t)`` at that point: ``t0`` after initialization, ``t + h`` after
``do_step(t, h)`` (the times the master passes, so a master counting ``t0 + k*h`` gets exactly
those samples).

A relative ``waypoints.file`` is looked up in the FMU's resources folder first (the bundled
example is ``uavarm_core/data/waypoints_example.csv`` there), then in the working directory.
A missing or malformed file makes exitInitializationMode return fmi2Error with a message naming
the file, the line and what is wrong, and every step is refused.
"""
import copy
import math
import os

import uavarm_boot

if getattr(uavarm_boot, "BOOT_API", 0) < 2:
    raise ImportError(f"uavarm_boot at {uavarm_boot.__file__} is too old (BOOT_API < 2)")
boot = uavarm_boot.load_bundled(__file__, "uavarm_boot")  # this FMU's own copy
core = boot.load_bundled(__file__, "uavarm_core", submodules=("fmi_support", "reference"))
fmi = core.fmi_support

_NAN = float("nan")


def _string_start(resources, name):
    """The start value of String variable ``name`` in this FMU's modelDescription, or None."""
    if not resources:
        return None
    try:
        import xml.etree.ElementTree as ET

        root = ET.parse(os.path.join(resources, os.pardir, "modelDescription.xml")).getroot()
        for sv in root.iter("ScalarVariable"):
            if sv.get("name") == name:
                el = sv.find("String")
                return el.get("start") if el is not None else None
    except Exception:  # no readable modelDescription (an in-process test): keep the default
        return None
    return None


class UAVARMReference(boot.CoreSlave):
    """The reference FMU; variables from ``fmi_support.reference_spec()``."""

    NUMPY_IN_STEP = False  # the reference is sampled on floats (ReferenceGenerator.sample_list)

    def __init__(self, **kwargs):
        super().__init__(spec=fmi.reference_spec(), params_factory=core.reference.ReferenceParams,
                         core=core, **kwargs)
        self._gen = None          # ReferenceGenerator once initialized
        self._gen_params = None   # the parameter values it was built with
        self._t = 0.0             # current communication point
        self._y = None            # output values (spec order) at self._t
        # The modelDescription's start value is this FMU's default. SSP tools set no String
        # from a parameter set (OMSimulator 2.1.3 reads none from an SSV, FMPy's master sets
        # none), so an SSP whose scenario needs a waypoint file writes it as the start value
        # of the FMU it embeds (uavarm.cosim.ssp), and it must hold without any host setting it.
        start = _string_start(self.resources, "waypoints.file")
        if start:
            self.params.waypoints.file = start

    def _waypoint_base_dir(self, filename):
        """Folder that a relative ``waypoints.file`` is taken relative to (None: the cwd)."""
        if not filename or os.path.isabs(filename) or not self.resources:
            return self.resources
        if not os.path.exists(os.path.join(self.resources, filename)) and os.path.exists(filename):
            return None
        return self.resources

    def _build_generator(self):
        values = self.param_values()
        params = copy.deepcopy(self.params)
        filename = params.waypoints.file
        try:
            gen = core.reference.ReferenceGenerator(params, self._waypoint_base_dir(filename))
        except core.reference.WaypointError as exc:
            if exc.line is None and filename and not os.path.isabs(filename):
                raise core.reference.WaypointError(
                    exc.path, None, f"{exc.reason} (a relative waypoints.file is looked up in the FMU "
                    f"resources folder {self.resources}, then in the working directory {os.getcwd()})") from None
            raise
        return gen, values

    def _sample(self, gen, t):
        # REF_OUTPUTS is the spec's order of outputs (fmi_support.reference_spec).
        return gen.sample_list(t)

    def _undefined(self, y, t):
        """Why the samples ``y`` at ``t`` cannot be outputs (the first that is not finite), or
        None. The step, the initialization and the outputs at t0 refuse with it: no NaN is ever
        an output with fmi2OK."""
        if math.isfinite(sum(y)):  # one sum in C for the common case
            return None
        bad = next((k for k, v in enumerate(y) if not math.isfinite(v)), None)
        if bad is None:
            return None
        return (f"the reference is not defined at t = {boot.fmt_time(t)} s "
                f"({self._output_names[bad]} = {y[bad]!r})")

    def _defined_sample(self, gen, t):
        """``_sample``, refused with ParameterError (``_undefined``) where it is not finite."""
        y = self._sample(gen, t)
        why = self._undefined(y, t)
        if why is not None:
            raise core.reference.ParameterError(why)
        return y

    # -- hooks -------------------------------------------------------------------------------

    def _invalidate(self):
        if not self._initialized:
            self._y = None

    def _initialize(self):
        self._t = self._t0
        gen, values = self._build_generator()
        self._y = self._defined_sample(gen, self._t)  # no generator kept when refused
        self._gen, self._gen_params = gen, values

    def _output_values(self):
        if self._y is None:
            # No generator can be built from the parameters, or its sample is not finite
            # (initialization mode, or a failed instance): no outputs. NaN with fmi2Error naming
            # the problem; nothing is cached.
            try:
                gen = self._gen if self._gen is not None else self._build_generator()[0]
                y = self._defined_sample(gen, self._t0 if not self._initialized else self._t)
            except Exception as exc:
                self._error(f"{self.modelName}: the outputs are undefined: {exc}")
                return [_NAN] * len(self._output_names)
            self._y = y
        return self._y

    def _step(self, t, h):
        t_next = t + h
        # A master that counts t0 + k h (the kit's, and the core loop) reads the next outputs
        # at that instant, which t + h can miss by an ulp: sample on that grid when t lies on
        # it, so the reference is the same number on every path.
        k = round((t_next - self._t0) / h)
        on_grid = self._t0 + k * h
        if abs(on_grid - t_next) <= 4.0 * math.ulp(t_next):
            t_next = on_grid
        y = self._sample(self._gen, t_next)
        why = self._undefined(y, t_next)
        if why is not None:
            self._error(f"step from t = {boot.fmt_time(t)} s by h = {h!r} s refused: {why}; state unchanged")
            return False
        self._y = y
        self._t = t_next
        return True

    def _capture(self):
        return {"t": self._t, "initialized_generator": self._gen is not None}

    def _restore(self, state):
        self._t = float(state["t"])
        self._y = None
        if not state["initialized_generator"]:
            self._gen, self._gen_params = None, None
            return
        if self._gen is None or self._gen_params != self.param_values():
            self._gen, self._gen_params = self._build_generator()
        y = self._sample(self._gen, self._t)
        # not finite: no outputs cached, _output_values refuses them with the reason
        self._y = y if self._undefined(y, self._t) is None else None
