"""Write a benchmark's table into README.md between ``<!-- NAME:begin -->`` and
``<!-- NAME:end -->`` (the speed and results blocks). A benchmark runs as a script of this
folder, which Python puts first on the path."""
import re
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def write_readme_block(name: str, text: str) -> bool:
    """Replace the block ``name`` of README.md with ``text``; False (and a message) if the
    README has no such block."""
    body = README.read_text()
    new, n = re.subn(rf"(<!-- {name}:begin -->\n)(?:.*?\n)?(<!-- {name}:end -->)",
                     lambda m: m.group(1) + text + "\n" + m.group(2), body, flags=re.S)
    if n != 1:
        print(f"README.md has no <!-- {name}:begin/end --> markers", file=sys.stderr)
        return False
    README.write_text(new)
    return True
