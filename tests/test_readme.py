"""The README's library example runs as written."""

import re
from pathlib import Path

import numpy as np


def test_readme_example_runs():
    text = (Path(__file__).parent.parent / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 2
    namespace = {}
    for code in blocks:
        exec(compile(code, "README.md", "exec"), namespace)
    assert namespace["A"].shape == (10, 10)
    # at zero voltage and rest, only gravity accelerates joint 4 (prismatic along z)
    xdot = np.asarray(namespace["xdot"])
    assert xdot[7] < 0 and np.allclose(np.delete(xdot, 7), 0.0, atol=1e-12)
    np.testing.assert_allclose(namespace["sol"].xs[-1, 0], -1 / 6, rtol=1e-10)
