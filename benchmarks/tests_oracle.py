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
