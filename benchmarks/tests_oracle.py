"""The tests' Pinocchio oracle (``tests/oracle.py``) for the benchmarks' "aba units".

Loaded from its file with an explicit spec, so that no benchmark puts ``tests/`` on
``sys.path``. A benchmark runs as a script of this folder, which Python puts first on the path.
"""
import importlib.util
import sys
from pathlib import Path

_ORACLE = Path(__file__).resolve().parents[1] / "tests" / "oracle.py"


def oracle():
    """The module ``tests/oracle.py`` (``pinocchio_model``, ``pin_config``); needs Pinocchio."""
    module = sys.modules.get("oracle")
    if module is None:
        spec = importlib.util.spec_from_file_location("oracle", _ORACLE)
        module = importlib.util.module_from_spec(spec)
        sys.modules["oracle"] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules["oracle"]
            raise
    return module


def aba_call():
    """A call of Pinocchio's ``aba`` on the default arm at a fixed random state, or None
    without Pinocchio: the benchmarks' unit of speed ("aba units"), which each of them times
    in its own process beside its own figures."""
    try:
        import pinocchio as pin
    except ImportError:
        return None
    import numpy as np

    from uavarm.core.chain import arm_chain
    from uavarm.core.params import ModelParams
    from uavarm.core.rotation import euler_to_rot

    o = oracle()
    model = o.pinocchio_model(arm_chain(ModelParams()))
    data = model.createData()
    rng = np.random.default_rng(1)
    R = euler_to_rot(rng.normal(scale=0.3, size=3))
    q, xi, tau = rng.normal(size=2), rng.normal(size=8), rng.normal(size=8)
    qp = o.pin_config(np.zeros(3), R, q)
    return lambda: pin.aba(model, data, qp, xi, tau)
