"""The README's library example runs as written."""

import re
from pathlib import Path

import numpy as np


def test_readme_example_runs(monkeypatch):
    root = Path(__file__).parent.parent
    monkeypatch.chdir(root)  # the examples name files relative to the repository
    text = (root / "README.md").read_text()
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
    # URDF arm stretched horizontally: the shoulder holds every distal weight at its lever arm
    # (upper arm 8.4 kg at 0.2125 m, forearm 2.3 kg at 0.621 m, wrists 1.2, 1.2, 0.19 kg at
    # 0.817, 0.907, 0.912 m: the link lengths and centres of mass in arm6.urdf)
    g_flat = np.asarray(namespace["g_flat"])
    moment = 8.4 * 0.2125 + 2.3 * 0.621 + 1.2 * 0.817 + 1.2 * 0.907 + 0.19 * 0.912
    np.testing.assert_allclose(g_flat[1], 9.81 * moment, rtol=1e-12)
    assert np.all(np.abs(g_flat) < namespace["robot"].limits.effort)
    assert namespace["arm_plant"].motors.n == 6
    # write-your-own controller: PD + gravity at the equilibrium it should have (on q_r), the
    # library's GravityCompensation giving the same voltages, and plain PD short by e with
    # Kp e = R_R g(q_r - e) / (N_m C_M) (point masses: g closed form)
    q_r = np.array([0.3, 0.4])
    lin_mine, lin_plain = namespace["lin_mine"], namespace["lin_plain"]
    assert bool(lin_mine.converged) and bool(lin_plain.converged)
    np.testing.assert_allclose(lin_mine.y, [0.3, 0.0, 0.4, 0.0], atol=1e-12)

    def g(q):
        c1, c12 = np.cos(q[0]), np.cos(q[0] + q[1])
        return 9.81 * np.array([(1.3 * 0.2 + 0.7 * 0.5) * c1 + 0.7 * 0.15 * c12, 0.7 * 0.15 * c12])

    e = np.asarray(q_r - lin_plain.y[::2])
    np.testing.assert_allclose(80.0 * e, 2.0 * g(q_r - e) / (50.0 * 0.05), rtol=1e-10)
    ref = namespace["jd"].control.ReferenceSample(q_r, np.zeros(2), np.zeros(2))
    q_d = np.array([0.25, 0.5])
    u_mine, _ = namespace["mine"](0.0, q_d, np.zeros(2), ref, np.zeros(0))
    u_lib, _ = namespace["library"](0.0, q_d, np.zeros(2), ref, np.zeros(0))
    np.testing.assert_allclose(u_mine, u_lib, rtol=1e-13)
    np.testing.assert_allclose(namespace["sim"].q[-1], q_r, atol=1e-4)
