"""Generate the C of the native FMUs from the Python core, at build time.

A native FMU's ``sources/`` holds

- the FMI 2.0 layer, written by hand once for the models (``fmu_src/native``:
  ``fmi2Functions.c``, ``util.c``, ``util.h``, ``instance.h`` and the standard's three headers,
  vendored unmodified);
- the model's own hand-written FMI behaviour (``plant.c``, ``controller.c``, ``sensors.c``,
  or ``reference.c`` with ``waypoints.c`` / ``waypoints.h``): the sub-step loop, the held
  outputs, the waypoint parser. It holds no equation;
- two generated files, written here: ``model.h`` (the model's constants and the prototypes of
  its kernels) and ``<Model>_model.c`` (the value-reference table with start values and input
  envelope from ``uavarm_core.fmi_support.*_spec()``, the tables the model needs - parameter
  rules, the kernels' folded slots, limits - and the traced kernels' C, from the same
  ``codegen.KernelSource`` the Python core runs);
- ``all.c``, which includes the rest in order: the one file ``<SourceFiles>`` lists.

Every number and message that the Python side also uses is read from its Python table here
and written into the generated C, so the two cannot disagree. :func:`model_sources` is the API
(``build_fmu.platforms`` compiles its result).

The kernels are emitted with the prefix ``uavarm_k_`` (``step_free`` -> ``uavarm_k_step_free``)
so that their short names cannot meet a C library's.
"""
from __future__ import annotations

import importlib
import math
import re
import sys
from pathlib import Path
from typing import Callable, Mapping

from uavarm.core.codegen import c_array, c_double, c_string

__all__ = ["HAND_FILES", "KERNEL_PREFIX", "MODELS", "NATIVE_DIR", "model_sources"]

ROOT = Path(__file__).resolve().parents[1]
NATIVE_DIR = ROOT / "fmu_src" / "native"
KERNEL_PREFIX = "uavarm_k_"

# The layer's files, copied into every native FMU's sources/ (the headers flat beside them,
# so that no include path is needed: a tool compiles sources/all.c as it is).
COMMON_FILES = ("include/fmi2Functions.h", "include/fmi2FunctionTypes.h", "include/fmi2TypesPlatform.h",
                "instance.h", "util.h", "util.c", "layer.c", "fmi2Functions.c")
# The FMI 3.0 FMUs': the same layer files with fmi3Functions.c instead of
# fmi2Functions.c, the FMI 3 headers, and FMI 2's type header (the hooks' types, instance.h).
COMMON_FILES_FMI3 = ("include/fmi3Functions.h", "include/fmi3FunctionTypes.h", "include/fmi3PlatformTypes.h",
                     "include/fmi2FunctionTypes.h", "include/fmi2TypesPlatform.h",
                     "instance.h", "util.h", "util.c", "layer.c", "fmi3Functions.c")
# The FMI versions model_sources writes: the layer file all.c includes first, and the files.
LAYERS = {2: ("fmi2Functions.c", COMMON_FILES), 3: ("fmi3Functions.c", COMMON_FILES_FMI3)}
# First in all.c: with mingw-w64, its own C99 printf and strtod rather than msvcrt's (whose "%g"
# writes three-digit exponents), so that a third party's mingw build prints the same messages.
MINGW_STDIO = ("#if defined(__MINGW32__) && !defined(__USE_MINGW_ANSI_STDIO)\n"
               "#define __USE_MINGW_ANSI_STDIO 1\n#endif\n")

# Each model's hand-written files (fmu_src/native), the .c ones included by all.c in this order.
HAND_FILES = {
    "UAVARMPlant": ("plant.c",),
    "UAVARMController": ("controller.c",),
    "UAVARMReference": ("waypoints.h", "waypoints.c", "reference.c"),
    "UAVARMSensors": ("sensors.c",),
    "UAVARMEstimator": ("estimator.c",),
}
MODELS = tuple(HAND_FILES)


# ---------------------------------------------------------------------------------------------
# C text helpers
# ---------------------------------------------------------------------------------------------

def kernel_c(src) -> str:
    """The C of a ``codegen.KernelSource`` under its prefixed name."""
    text, n = re.subn(rf"^void {re.escape(src.name)}\(", f"void {KERNEL_PREFIX}{src.name}(", src.c, count=1,
                      flags=re.M)
    if n != 1:
        raise ValueError(f"kernel {src.name}: its C does not start with 'void {src.name}('")
    # A kernel need not read every constant vector it takes (the outputs kernel reads no rotor
    # constant): mark them used, for -Wextra -Werror.
    used = "".join(f"    (void){a};\n" for a, _ in tuple(src.inputs) + tuple(src.constants))
    return text.replace("\n{\n", "\n{\n" + used, 1)


def kernel_prototype(src) -> str:
    args = [f"const double *restrict {a}" for a, _ in tuple(src.inputs) + tuple(src.constants)]
    return f"void {KERNEL_PREFIX}{src.name}({', '.join(args + ['double *restrict out'])});"


def _kernel_block(sources) -> tuple[str, str]:
    """(prototypes with sizes, definitions) of a list of KernelSources."""
    protos, defs = [], []
    for src in sources:
        sizes = ", ".join(f"{a}[{n}]" for a, n in tuple(src.inputs) + tuple(src.constants))
        name = src.name.upper()
        protos.append(f"/* {src.name}({sizes}) -> out[{src.n_out}] */")
        protos.append(f"#define K_{name}_N_OUT {src.n_out}")
        for a, n in tuple(src.inputs) + tuple(src.constants):
            protos.append(f"#define K_{name}_N_{a.upper()} {n}")
        protos.append(kernel_prototype(src))
        defs.append(kernel_c(src))
    return "\n".join(protos) + "\n", "\n".join(defs)


# ---------------------------------------------------------------------------------------------
# The variable table
# ---------------------------------------------------------------------------------------------

_TYPES = {"Real": "VAR_REAL", "Integer": "VAR_INTEGER", "String": "VAR_STRING"}
_CAUSALITIES = {"parameter": "CAUSALITY_PARAMETER", "input": "CAUSALITY_INPUT", "output": "CAUSALITY_OUTPUT"}


def _var_rows(spec, envelope: Mapping[str, tuple]) -> list[str]:
    rows = []
    for vr, v in enumerate(spec.variables):
        real = c_double(v.start) if v.kind == "Real" and v.start is not None else "0.0"
        integer = str(int(v.start)) if v.kind == "Integer" and v.start is not None else "0"
        string = c_string(v.start) if v.kind == "String" and v.start is not None else "NULL"
        bound, unit, what = envelope.get(v.name, (math.inf, "", ""))
        rows.append(f"    /* {vr} */ {{{c_string(v.name)}, {_TYPES[v.kind]}, {_CAUSALITIES[v.causality]}, "
                    f"{real}, {integer}, {string}, {c_double(bound)}, {c_string(unit)}, {c_string(what)}}}")
    return rows


def _common_header(spec, guid: str, build_id: str, envelope: Mapping[str, tuple]) -> str:
    names = [v.name for v in spec.variables]
    return (f"#define MODEL_NAME {c_string(spec.model_name)}\n"
            f"#define INSTANTIATION_TOKEN {c_string(guid)}\n"
            f"#define BUILD_ID {c_string(build_id)}\n"
            f"#define MODEL_VERSION {c_string(_kit_version())}\n"
            f"#define N_VARS {len(names)}\n"
            f"#define N_INPUTS {len(spec.names('input'))}\n"
            f"#define N_OUTPUTS {len(spec.names('output'))}\n"
            f"#define N_ENVELOPE {len(envelope)}\n")


def _common_tables(spec, envelope: Mapping[str, tuple]) -> str:
    vr_of = {v.name: k for k, v in enumerate(spec.variables)}
    out = ["const VarInfo MODEL_VARS[N_VARS] = {", ",\n".join(_var_rows(spec, envelope)), "};", ""]
    out.append(c_array("fmi2ValueReference", "INPUT_VRS", [str(vr_of[n]) for n in spec.names("input")]))
    out.append(c_array("fmi2ValueReference", "OUTPUT_VRS", [str(vr_of[n]) for n in spec.names("output")]))
    out.append(c_array("fmi2ValueReference", "ENVELOPE_VRS", [str(vr_of[n]) for n in envelope]))
    return "\n".join(out)


def _kit_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("uavarm")
    except PackageNotFoundError:
        return "unknown"


# ---------------------------------------------------------------------------------------------
# What the slaves know: imported from their scripts (one source for the envelope)
# ---------------------------------------------------------------------------------------------

def _slave_module(name: str):
    """A slave script of ``fmu_src`` (its module-level tables: limits, envelope)."""
    folder = str(ROOT / "fmu_src")
    if folder not in sys.path:
        sys.path.insert(0, folder)
    if not (ROOT / "fmu_src" / "uavarm_core").is_dir() and "uavarm_core" not in sys.modules:
        # An installed wheel has the core as uavarm.core only; the slaves import it by its name
        # inside an FMU (helper B: the native build from a wheel).
        sys.modules["uavarm_core"] = importlib.import_module("uavarm.core")
    return importlib.import_module(name)


def _plant_envelope(n: int) -> dict:
    """The plant slave's input envelope for ``n`` joints ({input: (bound, unit, what)}), in its order."""
    return dict(_slave_module("uavarm_plant_slave").input_envelope(n))


def _controller_envelope(spec, n: int) -> dict:
    slave = _slave_module("uavarm_controller_slave")
    inputs = set(spec.names("input"))
    return {k: b for k, b in slave.input_envelope(n).items() if k in inputs}


# ---------------------------------------------------------------------------------------------
# The models
# ---------------------------------------------------------------------------------------------

def _folded_rows(folded, param_vr: Mapping[str, int]) -> list[str]:
    rows = []
    for f in folded:
        names = ", ".join(f.params)
        vrs = [str(param_vr[n]) for n in f.params if n in param_vr][:4]
        vrs += ["-1"] * (4 - len(vrs))
        rows.append(f"    {{{c_string(f.vector)}, {f.slot}, {f.index}, {c_string(names)}, {{{', '.join(vrs)}}}}}")
    return rows


_FOLDED_STRUCT = """\
/* A constant slot the step kernels fold to zero (traced for the default parameters): a
 * parameter set that makes it nonzero is refused at exitInitializationMode naming `params`. */
typedef struct {
    const char *vector; /* the kernels' constant vector */
    int slot;           /* index in it */
    int index;          /* index in the setup kernel's output */
    const char *params; /* the parameters it depends on, ", "-separated ("" if none can move it) */
    int vrs[4];         /* their value references (-1: none) */
} FoldedSlot;
"""


def _plant(spec, guid, build_id, arm) -> tuple[str, str]:
    from uavarm.core import fmi_support, plant

    slave = _slave_module("uavarm_plant_slave")
    envelope = _plant_envelope(arm.n)
    setup = plant.setup_sources(arm)
    step = plant.shipped_kernels(arm)["plant"]
    by_name = {k.name: k for k in step}
    vr_of = {v.name: k for k, v in enumerate(spec.variables)}
    params = spec.names("parameter")
    if tuple(setup.params) != tuple(params):
        raise ValueError("plant.setup_sources() takes the parameters in another order than plant_spec()")
    n = (by_name["outputs"].inputs[0][1] - 4 - 13) // 2
    if by_name["outputs"].inputs[1] != ("held", 10 + n):
        raise ValueError(f"the outputs kernel takes {by_name['outputs'].inputs}: expected s and held[{10 + n}]")
    size = 13 + 2 * n
    u, wind, f_ext = fmi_support.plant_step_inputs({name: name for name in spec.names("input")}, n)
    step_inputs = list(u) + list(wind) + list(f_ext)
    out_names = plant.output_names(n)
    layout = {name: (start, k) for name, start, k in setup.layout}
    consts = [a for a, _ in by_name["step_free"].constants]
    if consts != list(plant.SETUP_VECTORS[:3]):
        raise ValueError(f"the step kernels take {consts}, plant_setup gives {plant.SETUP_VECTORS}")
    # The aerodynamic step kernels and the outputs take the aero vector too (plant.plant_kernels).
    for name in ("step_free_aero", "step_force_aero", "outputs"):
        if [a for a, _ in by_name[name].constants] != list(plant.SETUP_VECTORS):
            raise ValueError(f"{name} takes {by_name[name].constants}, plant_setup gives {plant.SETUP_VECTORS}")
    kernels = list(step) + list(setup.kernels)
    protos, defs = _kernel_block(kernels)
    header = [_common_header(spec, guid, build_id, envelope),
              f"#define N_JOINTS {n}",
              f"#define STATE_SIZE {size} /* x = [p, quat, q, v_B, omega_B, dq] (plant.StateLayout) */",
              f"#define N_S {size + 4} /* the step kernels' s: x, then the four thrusts */",
              f"#define N_STEP_INPUTS {len(step_inputs)} /* c[0:N_STEP_INPUTS]: u, wind, F_ext */",
              f"#define N_C {by_name['step_free'].inputs[1][1]} /* c: the inputs, then plant_tail's 4 */",
              f"#define FORCE_AT {step_inputs.index('F_ext.x')} /* c[FORCE_AT..+2]: the tool force */",
              f"#define WIND_AT {step_inputs.index('wind.x')} /* c[WIND_AT..+2]: the wind */",
              f"#define N_RESULT {by_name['step_free'].n_out} /* s after the sub-step, then the envelope */",
              f"#define N_PARAMS {len(params)}",
              f"#define N_SETUP {setup.kernels[0].n_out}",
              *(f"#define SETUP_{name.upper()}_AT {start}\n#define SETUP_{name.upper()}_N {k}"
                for name, (start, k) in layout.items()),
              f"#define N_FOLDED {len(setup.folded)}",
              f"#define VR_H_MAX {vr_of['solver.h_max']}",
              "/* The validity envelope (plant.MAX_*; the joints' limits are in SETUP_PLANT, plant.joint_limits)",
              " * and the slave's MAX_SUBSTEPS. */",
              f"#define MAX_SPEED {c_double(plant.MAX_SPEED)}",
              f"#define MAX_BODY_RATE {c_double(plant.MAX_BODY_RATE)}",
              f"#define JOINT_LIMITS_AT {6 + 2 * n} /* in the plant vector: rate, lower, upper limits (N_JOINTS each) */",
              "extern const char *const JOINT_NAMES[N_JOINTS]; /* the URDF joints' names */",
              f"#define MAX_DISTANCE {c_double(plant.MAX_DISTANCE)}",
              f"#define MAX_SUBSTEPS {int(slave.MAX_SUBSTEPS)}",
              "",
              _FOLDED_STRUCT,
              "extern const FoldedSlot FOLDED[];",
              "/* The parameter rules (validate_plant_params): why the parameters are impossible, or 0. */",
              "struct ModelInstance;\nint check_parameters(const struct ModelInstance *inst, char *why, size_t size);",
              "extern const fmi2ValueReference PARAM_VRS[N_PARAMS]; /* plant_setup's p, in order */",
              "extern const fmi2ValueReference STEP_INPUT_VRS[N_STEP_INPUTS]; /* c's inputs, in order */",
              "extern const int OUTPUT_AT[N_OUTPUTS]; /* OUTPUT_VRS[k] is the outputs kernel's out[OUTPUT_AT[k]] */",
              "",
              protos]
    body = [_common_tables(spec, envelope),
            c_array("fmi2ValueReference", "PARAM_VRS", [str(vr_of[p]) for p in params]),
            c_array("fmi2ValueReference", "STEP_INPUT_VRS", [str(vr_of[p]) for p in step_inputs]),
            c_array("int", "OUTPUT_AT", [str(out_names.index(name)) for name in spec.names("output")]),
            "const char *const JOINT_NAMES[N_JOINTS] = {" + ", ".join(c_string(j) for j in arm.joint_names()) + "};\n",
            "const FoldedSlot FOLDED[" + str(max(len(setup.folded), 1)) + "] = {\n"
            + (",\n".join(_folded_rows(setup.folded, vr_of)) or '    {"", 0, 0, "", {-1, -1, -1, -1}}') + "\n};\n",
            _parameter_rules_c(spec, params_rules("UAVARMPlant", arm), "plant_rules"),
            defs]
    return "\n".join(header), "\n".join(body)


def _parameter_rules_c(spec, rules, kernel_name: str) -> str:
    """``check_parameters``: the parameter rules (``paramtools.Rule``), in the order Python
    checks them, as one traced kernel of 1.0/0.0 flags and a table of their messages; the
    first failing rule's message is written with the values of its names."""
    from uavarm.core.paramtools import rules_source

    params = spec.names("parameter")
    vr_of = {v.name: k for k, v in enumerate(spec.variables)}
    src = rules_source(kernel_name, rules, params)
    width = max((len(r.names) for r in rules), default=1)
    rows = []
    for r in rules:
        vrs = [str(vr_of[n]) for n in r.names] + ["0"] * (width - len(r.names))
        rows.append(f"    {{{c_string(r.message)}, {len(r.names)}, {{{', '.join(vrs)}}}}}")
    protos, defs = _kernel_block([src])
    return (protos + defs + "\n"
            f"/* The rules of {kernel_name}: message template (paramtools.Rule.message), its values. */\n"
            "static const struct {\n    const char *message;\n    int n;\n"
            f"    fmi2ValueReference vrs[{width}];\n}} RULES[{max(len(rows), 1)}] = {{\n"
            + ",\n".join(rows) + "\n};\n\n"
            "int check_parameters(const struct ModelInstance *inst, char *why, size_t size) {\n"
            "    double p[N_PARAMS], ok[" + str(max(len(rows), 1)) + "];\n"
            "    for (int i = 0; i < N_PARAMS; i++) {\n"
            "        fmi2ValueReference vr = PARAM_VRS[i];\n"
            "        p[i] = MODEL_VARS[vr].type == VAR_INTEGER ? (double)inst->integer[vr] : inst->real[vr];\n"
            "    }\n"
            f"    {KERNEL_PREFIX}{kernel_name}(p, ok);\n"
            f"    for (int k = 0; k < {len(rows)}; k++) {{\n"
            "        if (ok[k] != 0.0)\n            continue;\n"
            f"        char text[{width}][32];\n        const char *values[{width}];\n"
            "        for (int j = 0; j < RULES[k].n; j++) {\n"
            "            fmi2ValueReference vr = RULES[k].vrs[j];\n"
            "            if (MODEL_VARS[vr].type == VAR_INTEGER)\n"
            "                snprintf(text[j], sizeof(text[j]), \"%d\", inst->integer[vr]);\n"
            "            else\n"
            "                fmt_repr(inst->real[vr], text[j]);\n"
            "            values[j] = text[j];\n"
            "        }\n"
            "        format_template(why, size, RULES[k].message, values, RULES[k].n);\n"
            "        return 1;\n"
            "    }\n"
            "    return 0;\n"
            "}\n")


def _controller(spec, guid, build_id, arm) -> tuple[str, str]:
    from uavarm.core import control_law as law
    from uavarm.core import controller

    envelope = _controller_envelope(spec, arm.n)
    setup = controller.setup_sources(arm)
    steps = {src.name: src for src in controller.shipped_kernels(arm)["controller"]}
    vr_of = {v.name: k for k, v in enumerate(spec.variables)}
    params = spec.names("parameter")
    if tuple(setup.params) != tuple(params):
        raise ValueError("controller.setup_sources() takes the parameters in another order than controller_spec()")
    inputs = spec.names("input")
    n = sum(1 for name in inputs if re.fullmatch(r"q[0-9]+", name))
    n_u = 4 + n
    # The law's flat outputs under their FMU names, as the slave maps them (its _from_law).
    from uavarm.core.signals import DIAGNOSTIC_NAMES, u_names

    U_NAMES = u_names(arm.n)
    law_names = tuple(U_NAMES) + tuple(DIAGNOSTIC_NAMES[k] for k in law.DIAGNOSTICS)
    if len(U_NAMES) != n_u:
        raise ValueError(f"signals.U_NAMES has {len(U_NAMES)} commands, the controller's inputs {n} joints")
    kernels, rows, folded_rows = [], [], []
    max_state = max_setup = 0
    modes = sorted((value, mode) for value, mode in controller.MODES.items() if mode in controller.arm_modes(arm))
    for value, mode in modes:
        step = steps[law.kernel_name(mode)]
        su = setup.kernels[mode]
        layout = {name: (start, k) for name, start, k in setup.layouts[mode]}
        if [a for a, _ in step.constants] != list(layout):
            raise ValueError(f"{step.name} takes {step.constants}, its setup gives {setup.layouts[mode]}")
        n_state = step.inputs[0][1] - len(inputs)
        k_y = n_u + len(law.DIAGNOSTICS)
        if step.n_out != k_y + 2 * n_state:
            raise ValueError(f"{step.name}: {step.n_out} outputs, expected {k_y} + 2 x {n_state}")
        max_state, max_setup = max(max_state, n_state), max(max_setup, su.n_out)
        kernels += [su, step]
        fold = setup.folded[mode]
        at = len(folded_rows)
        folded_rows += _folded_rows(fold, vr_of)
        rows.append(f"    {{{value}, {c_string(mode)}, {KERNEL_PREFIX}{su.name}, {KERNEL_PREFIX}{step.name}, "
                    f"{su.n_out}, {layout['chain'][0]}, {layout['gains'][0]}, {n_state}, {step.n_out}, {at}, "
                    f"{len(fold)}}}")
    chain_n = setup.layouts[modes[0][1]][0][2]
    protos, defs = _kernel_block(kernels)
    header = [_common_header(spec, guid, build_id, envelope),
              f"#define N_JOINTS {n}",
              f"#define N_U {n_u} /* the commands u.f, u.tau_x, u.tau_y, u.tau_z, u.tau_q... */",
              f"#define N_LAW_Y {n_u + len(law.DIAGNOSTICS)} /* the law's outputs: u, then the diagnostics */",
              f"#define N_PARAMS {len(params)}",
              f"#define N_LAWS {len(modes)}",
              f"#define MAX_LAW_STATE {max_state}",
              f"#define MAX_SETUP {max_setup}",
              f"#define QUAT_AT {inputs.index('quat.w')} /* x[QUAT_AT..+3]: the attitude quaternion */",
              f"#define THETA_AT {inputs.index('ref.euler.theta')} /* x[THETA_AT]: the reference EE pitch */",
              f"#define CHAIN_TOTAL_MASS_AT {chain_n - 2} /* the chain vector ends with total_mass, g */",
              f"#define CHAIN_G_AT {chain_n - 1}",
              f"#define VR_MODE {vr_of['mode']}",
              f"#define VR_EULER_MARGIN {vr_of['limits.euler_margin']}",
              f"#define DEFAULT_STEP {c_double(controller.DEFAULT_STEP)} /* controller.DEFAULT_STEP */",
              "",
              _FOLDED_STRUCT,
              "typedef void (*SetupKernel)(const double *p, const double *dt, double *out);",
              "typedef void (*StepKernel)(const double *x, const double *chain, const double *gains, double *out);",
              "/* One control law (controller.MODES): its setup kernel (p, dt) -> [chain, gains] and step kernel",
              " * (x = inputs + state; chain, gains) -> [u, diagnostics (N_LAW_Y), state, next state]. */",
              "typedef struct {",
              "    int mode;            /* the value of the parameter mode */",
              "    const char *name;",
              "    SetupKernel setup;",
              "    StepKernel step;",
              "    int n_setup, chain_at, gains_at; /* the setup kernel's output and where each vector starts */",
              "    int n_state;         /* the law's state */",
              "    int n_out;           /* the step kernel's outputs */",
              "    int folded_at, n_folded; /* its slots of FOLDED */",
              "} LawInfo;",
              "extern const LawInfo LAWS[N_LAWS];",
              "extern const FoldedSlot FOLDED[];",
              "extern const fmi2ValueReference PARAM_VRS[N_PARAMS]; /* the setup kernels' p, in order */",
              "extern const int LAW_OUT_AT[N_OUTPUTS]; /* OUTPUT_VRS[k] is the law's output LAW_OUT_AT[k] */",
              "struct ModelInstance;",
              "int check_parameters(const struct ModelInstance *inst, char *why, size_t size);",
              "",
              protos]
    body = [_common_tables(spec, envelope),
            c_array("fmi2ValueReference", "PARAM_VRS", [str(vr_of[p]) for p in params]),
            c_array("int", "LAW_OUT_AT", [str(law_names.index(name)) for name in spec.names("output")]),
            "const FoldedSlot FOLDED[" + str(max(len(folded_rows), 1)) + "] = {\n"
            + (",\n".join(folded_rows) or '    {"", 0, 0, "", {-1, -1, -1, -1}}') + "\n};\n",
            defs,
            "const LawInfo LAWS[N_LAWS] = {\n" + ",\n".join(rows) + "\n};\n",
            _parameter_rules_c(spec, params_rules("UAVARMController", arm), "controller_rules")]
    return "\n".join(header), "\n".join(body)


def _reference(spec, guid, build_id, arm) -> tuple[str, str]:
    from uavarm.core import reference

    protos, defs = _kernel_block(list(reference.kernel_sources()))
    tables_h, tables_c = reference.native_tables()
    header = [_common_header(spec, guid, build_id, {}), tables_h, protos]
    body = [_common_tables(spec, {}), tables_c, defs]
    return "\n".join(header), "\n".join(body)


def _sensors(spec, guid, build_id, arm) -> tuple[str, str]:
    """UAVARMSensors: the measurement kernels, the generator's C (``rng.c_source``, its
    constants read from uavarm_core.rng), the parameter rules and the model's constants, all
    from uavarm_core.sensors."""
    from uavarm.core import rng, sensors

    envelope = dict(_slave_module("uavarm_sensors_slave").input_envelope(arm))
    vr_of = {v.name: k for k, v in enumerate(spec.variables)}
    params = spec.names("parameter")
    inputs = spec.names("input")
    n = arm.n
    if list(spec.names("output")) != list(sensors.output_names(n)):
        raise ValueError("sensors_spec() lists the outputs in another order than SensorModel.output_list")
    protos, defs = _kernel_block(sensors.kernel_sources(n))
    vectors = {"IMU_P": sensors.IMU_P, "BIAS_P": sensors.BIAS_P, "MOCAP_P": sensors.MOCAP_P,
               "ENC_P": sensors.ENC_P}
    header = [_common_header(spec, guid, build_id, envelope),
              f"#define N_JOINTS {n}",
              f"#define N_JOINT_SLOTS {max(n, 1)} /* the encoder kernel's vectors (one slot at least) */",
              f"#define N_PARAMS {len(params)}",
              *(f"#define N_{name} {len(names)}" for name, names in vectors.items()),
              f"#define VR_SEED {vr_of['seed']}",
              f"#define VR_IMU_RATE {vr_of['imu.rate']}",
              f"#define VR_MOCAP_RATE {vr_of['mocap.rate']}",
              f"#define VR_ENC_RATE {vr_of['enc.rate']}",
              f"#define VR_LATENCY {vr_of['mocap.latency']}",
              "/* Where the kernels' inputs are in the input vector (INPUT_VRS order). */",
              f"#define IN_POSE {inputs.index('p.x')} /* p (3), quat (4) */",
              f"#define IN_OMEGA {inputs.index('omega.x')}",
              f"#define IN_Q {inputs.index('q1') if n else 0}",
              f"#define IN_SF {inputs.index('specific_force.x')}",
              "/* uavarm_core.sensors: the buffer, the limits and the generator's channels */",
              f"#define MOCAP_BUFFER {sensors.MOCAP_BUFFER}",
              f"#define MAX_SAMPLES {c_double(float(sensors.MAX_SAMPLES))}",
              f"#define MAX_SAMPLES_TEXT {c_string(str(sensors.MAX_SAMPLES))}",
              f"#define SENS_TIME_TOLERANCE {c_double(sensors.TIME_TOLERANCE)}",
              f"#define CH_BIAS {sensors.CH_BIAS}",
              *(f"#define CH_IMU{k} {c}" for k, c in enumerate(sensors.CH_IMU)),
              f"#define CH_MOCAP_P {sensors.CH_MOCAP_P}",
              f"#define CH_MOCAP_ATT {sensors.CH_MOCAP_ATT}",
              f"#define CH_MOCAP_DROP {sensors.CH_MOCAP_DROP}",
              f"#define CH_ENC {sensors.CH_ENC}",
              "",
              *(f"extern const fmi2ValueReference {name}_VRS[N_{name}]; /* sensors.{name} */"
                for name in vectors),
              "extern const fmi2ValueReference PARAM_VRS[N_PARAMS];",
              "struct ModelInstance;",
              "int check_parameters(const struct ModelInstance *inst, char *why, size_t size);",
              "",
              protos]
    body = [_common_tables(spec, envelope),
            c_array("fmi2ValueReference", "PARAM_VRS", [str(vr_of[p]) for p in params]),
            *(c_array("fmi2ValueReference", f"{name}_VRS", [str(vr_of[p]) for p in names])
              for name, names in vectors.items()),
            _parameter_rules_c(spec, sensors.SENSOR_RULES, "sensors_rules"),
            rng.c_source(),
            defs]
    return "\n".join(header), "\n".join(body)


def _estimator(spec, guid, build_id, arm) -> tuple[str, str]:
    """UAVARMEstimator: its step kernels (``estimator.kernel_sources``), the setup kernels
    (parameters -> constants, initial estimate), the rules, and the tables estimator.c reads:
    the value references of the samples in the order the core reads them, the history size
    and the layout of the kernels' results."""
    from uavarm.core import estimator as E

    slave = _slave_module("uavarm_estimator_slave")
    envelope = dict(slave.input_envelope(arm.n))
    steps = {k.name: k for k in E.kernel_sources()}
    setup, initial = E.setup_sources(arm)
    vr_of = {v.name: k for k, v in enumerate(spec.variables)}
    params = spec.names("parameter")
    if tuple(E.estimator_params(arm)) != tuple(params):
        raise ValueError("estimator.setup_sources() takes the parameters in another order than estimator_spec()")
    if tuple(E.output_names(arm.n)) != tuple(spec.names("output")):
        raise ValueError("Estimator.output_vector() gives the outputs in another order than estimator_spec()")
    for name, consts in (("est_predict", ["noise"]), ("est_update", ["mocap"]), ("est_outputs", ["noise"]),
                         ("joint_predict", ["joint"]), ("joint_update", ["joint"])):
        if [a for a, _ in steps[name].constants] != consts:
            raise ValueError(f"{name} takes {steps[name].constants}, estimator.c passes {consts}")
    k = E.constants_rec(lambda name: 1.0)
    at, layout = 0, []
    for name in E.SETUP_VECTORS:
        layout.append((name, at, len(k[name])))
        at += len(k[name])
    n = arm.n
    xyz = ("x", "y", "z")
    imu_u = [f"imu.gyro.{c}" for c in xyz] + [f"imu.acc.{c}" for c in xyz]
    mocap_z = [f"mocap.p.{c}" for c in xyz] + [f"mocap.quat.{c}" for c in ("w", "x", "y", "z")]
    enc_q = [f"enc.q{j}" for j in range(1, n + 1)]
    kernels = list(steps.values()) + [setup, initial]
    protos, defs = _kernel_block(kernels)
    header = [_common_header(spec, guid, build_id, envelope),
              f"#define N_JOINTS {n}",
              f"#define N_NOM {E.N_NOM} /* nominal state: p_W, v_W, q_WB, b_g, b_a */",
              f"#define N_ERR {E.N_ERR} /* error state: dp, dv, dtheta, db_g, db_a */",
              f"#define N_P {E.N_P} /* P's upper triangle, row-major */",
              f"#define N_U {E.N_U} /* an IMU sample: gyro, acc */",
              f"#define N_J {E.N_J} /* a joint filter: q, dq, P_qq, P_qdq, P_dqdq */",
              f"#define HISTORY {E.HISTORY} /* estimator.HISTORY: IMU nodes kept for the rollback */",
              f"#define QUAT_NORM_TOL {c_double(E.QUAT_NORM_TOL)} /* estimator.QUAT_NORM_TOL */",
              f"#define N_PARAMS {len(params)}",
              f"#define N_SETUP {setup.n_out}",
              *(f"#define SETUP_{name.upper()}_AT {start}\n#define SETUP_{name.upper()}_N {size}"
                for name, start, size in layout),
              f"#define N_INITIAL {initial.n_out} /* est_initial: x, P, u, joints */",
              f"#define VR_IMU_STAMP {vr_of['imu.stamp']}",
              f"#define VR_IMU_COUNT {vr_of['imu.count']}",
              f"#define VR_MOCAP_STAMP {vr_of['mocap.stamp']}",
              f"#define VR_MOCAP_COUNT {vr_of['mocap.count']}",
              f"#define VR_ENC_STAMP {vr_of['enc.stamp']}",
              f"#define VR_ENC_COUNT {vr_of['enc.count']}",
              "extern const fmi2ValueReference IMU_U_VRS[N_U];   /* gyro x y z, acc x y z */",
              "extern const fmi2ValueReference MOCAP_Z_VRS[7];   /* p x y z, quat w x y z */",
              "extern const fmi2ValueReference ENC_Q_VRS[N_JOINTS];",
              "extern const fmi2ValueReference PARAM_VRS[N_PARAMS]; /* the setup kernels' p, in order */",
              "struct ModelInstance;",
              "int check_parameters(const struct ModelInstance *inst, char *why, size_t size);",
              "",
              protos]
    body = [_common_tables(spec, envelope),
            c_array("fmi2ValueReference", "IMU_U_VRS", [str(vr_of[p]) for p in imu_u]),
            c_array("fmi2ValueReference", "MOCAP_Z_VRS", [str(vr_of[p]) for p in mocap_z]),
            c_array("fmi2ValueReference", "ENC_Q_VRS", [str(vr_of[p]) for p in enc_q]),
            c_array("fmi2ValueReference", "PARAM_VRS", [str(vr_of[p]) for p in params]),
            defs,
            _parameter_rules_c(spec, params_rules("UAVARMEstimator", arm), "estimator_rules")]
    return "\n".join(header), "\n".join(body)


def params_rules(model_name: str, arm=None) -> tuple:
    """The parameter rules the Python side checks for ``model_name`` and ``arm`` (default: the
    default arm; one table, both sides)."""
    from uavarm.core.arm import PAPER_ARM

    arm = PAPER_ARM if arm is None else arm
    if model_name == "UAVARMPlant":
        from uavarm.core.params import model_classes

        return tuple(model_classes(arm).plant_rules)
    if model_name == "UAVARMSensors":
        from uavarm.core.sensors import SENSOR_RULES

        return tuple(SENSOR_RULES)
    if model_name == "UAVARMEstimator":
        from uavarm.core.estimator import estimator_rules

        return tuple(estimator_rules(arm))
    from uavarm.core.controller import controller_rules

    return tuple(controller_rules(arm))


_GENERATORS: dict[str, Callable] = {
    "UAVARMPlant": _plant,
    "UAVARMController": _controller,
    "UAVARMReference": _reference,
    "UAVARMSensors": _sensors,
    "UAVARMEstimator": _estimator,
}


def _spec(model_name: str, arm):
    from uavarm.core import fmi_support

    if model_name == "UAVARMReference":
        return fmi_support.reference_spec()
    return {"UAVARMPlant": fmi_support.plant_spec, "UAVARMController": fmi_support.controller_spec,
            "UAVARMSensors": fmi_support.sensors_spec, "UAVARMEstimator": fmi_support.estimator_spec}[model_name](arm)


def model_sources(model_name: str, guid: str, build_id: str, fmi_version: int = 2, arm=None) -> dict[str, str]:
    """Every file of the native FMU ``model_name``'s ``sources/`` folder, by its name there.

    Parameters
    ----------
    model_name : {"UAVARMPlant", "UAVARMController", "UAVARMReference", "UAVARMSensors", "UAVARMEstimator"}
    guid : str
        The native FMU's GUID (its modelDescription's ``guid``): fmi2Instantiate refuses
        another one.
    build_id : str
        The build id, carried by serialized FMU states (a state of another build is refused).
    fmi_version : {2, 3}
        The FMI layer: 2 (``fmi2Functions.c``) or 3 (``fmi3Functions.c``). The model's
        files are the same; ``all.c`` includes the version's layer first, which defines
        ``FMI_VERSION``, so that the sources of either compile with no definition. Each FMU
        carries only its own layer: one ``all.c`` per version rather than one ``all.c`` with both
        layers behind a macro, so that a tool compiling ``sources/`` as
        ``buildDescription.xml`` says gets the FMU's version without a definition to pass.
    arm : uavarm_core.arm.Arm, optional
        The arm the plant and the controller are for (default: the default arm).

    Returns
    -------
    dict of str to str
        ``all.c`` (the one file to compile, it includes the others), ``model.h``,
        ``<model_name>_model.c`` (generated), the layer's and the model's hand-written files.
        No include path is needed: every file is at the top of ``sources/``.
    """
    if model_name not in _GENERATORS:
        raise ValueError(f"{model_name!r}: one of {MODELS}")
    if fmi_version not in LAYERS:
        raise ValueError(f"fmi_version {fmi_version!r}: one of {sorted(LAYERS)}")
    layer, common = LAYERS[fmi_version]
    for what, text in (("guid", guid), ("build id", build_id)):
        if not text or any(c.isspace() for c in text) or not text.isprintable():
            raise ValueError(f"{what} {text!r}: must be printable, without spaces")
    from uavarm.core.arm import PAPER_ARM

    arm = PAPER_ARM if arm is None else arm
    spec = _spec(model_name, arm)
    header, body = _GENERATORS[model_name](spec, guid, build_id, arm)
    stamp = (f"/* Generated by build_fmu/cgen.py from uavarm_core ({model_name}); do not edit: build the FMUs "
             f"again. */\n")
    files: dict[str, str] = {}
    for name in common + HAND_FILES[model_name]:
        path = NATIVE_DIR / name
        if not path.is_file():
            raise FileNotFoundError(f"{path}: a native FMU source is missing")
        files[Path(name).name] = path.read_text(encoding="utf-8")
    files["model.h"] = (stamp + "#ifndef UAVARM_MODEL_H\n#define UAVARM_MODEL_H\n\n"
                        + ("#include \"fmi2Functions.h\"\n\n" if fmi_version == 2 else
                           "#include \"fmi2FunctionTypes.h\" /* the hooks' types (instance.h) */\n\n") + header + "\n#endif /* UAVARM_MODEL_H */\n")
    model_c = f"{model_name}_model.c"
    files[model_c] = (stamp + "#include <math.h>\n#include <stddef.h>\n#include <stdio.h>\n\n#include \"instance.h\"\n"
                       "#include \"util.h\"\n\n" + body)
    units = [layer, "util.c", model_c] + [f for f in HAND_FILES[model_name] if f.endswith(".c")]
    files["all.c"] = (stamp + "/* The one translation unit of the FMU (<SourceFiles> lists this file). */\n"
                      + MINGW_STDIO + "".join(f'#include "{u}"\n' for u in units))
    return files
