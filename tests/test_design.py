"""Gradient-based PD design on a one-joint plant with a known optimum direction."""

import jax.numpy as jnp
import numpy as np

from jaxdelay.design import learn_pd_gains, pd_tracking_loss
from jaxdelay.model import DCMotors, OpenChain, Plant, paper_motors
from jaxdelay.reference import JointStep


def test_learning_reduces_tracking_loss_and_keeps_gains_positive():
    chain = OpenChain(
        "P",
        axes=[[1, 0, 0]],
        link_vectors=[[0.1, 0, 0]],
        com=[[0.05, 0, 0]],
        masses=[0.5],
        gravity=(0, 0, 0),
    )
    m = paper_motors()
    motor = DCMotors(**{k: getattr(m, k)[:1] for k in ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m")})
    plant = Plant(chain, motor)
    loss = pd_tracking_loss(
        plant, JointStep([0.0], [0.01], 0.1), 0.05, 1.0, 2e-3, 0.01, x0=jnp.zeros(2)
    )
    # without delay a larger Kp is always better; with tau = 0.05 s the loop has an optimum
    # bandwidth below ~1/tau, so the learned Kp / (N_v C_E) must land between 1 and 1/tau
    res = learn_pd_gains(
        loss,
        {"Kp": [1.0], "Kv": [1e-3]},
        learning_rate=0.2,
        max_steps=60,
        patience=15,
        progress=False,
    )
    assert res.best_loss < 0.5 * float(res.losses[0])
    bandwidth = float(res.params["Kp"][0] / motor.back_emf_gain()[0])
    assert 1.0 < bandwidth < 1 / 0.05
    assert np.all(np.asarray(res.params["Kv"]) > 0)
