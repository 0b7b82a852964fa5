"""mcarl: a JAX-native implementation of McARL (Morphology-Control-Aware RL for quadrupeds).

Pinned dependency set, and why
------------------------------
The stack must install from scratch on Python 3.11 and import together, with no package
downloading anything at import or run time. The constraints that decide the pins:

* brax 0.14.2 (newest) calls ``jax.device_put_replicated`` in ``brax.training.agents.ppo.train``;
  that function is deprecated in jax 0.9 and removed in jax 0.10. We benchmark against brax's PPO,
  so jax must stay below 0.10: jax/jaxlib 0.9.2 (newest 0.9.x).
* flax 0.12.7 and 0.12.8 require jax >= 0.10, so flax is pinned to 0.12.6 (requires jax >= 0.8.1).
* mujoco-mjx 4.x requires jax >= 0.10; mujoco-mjx 3.17.0 (newest 3.x) works with jax 0.9.2 and
  requires mujoco >= 3.17, so mujoco is pinned to the same 3.17.0 (the C library used as ground
  truth is then exactly the one MJX was released against).
* optax 0.2.9, orbax-checkpoint 0.12.13, ml-collections 1.1.0, chex 0.1.92: newest releases, all
  compatible with jax 0.9.2 (checked by installing into a fresh venv; see README).

When brax drops ``device_put_replicated`` the whole set can move to jax 0.10 / flax 0.12.8 /
mujoco(-mjx) 4.x together.
"""
from setuptools import find_packages, setup

CORE = [
    "jax[cpu]==0.9.2",
    "jaxlib==0.9.2",
    "brax==0.14.2",
    "flax==0.12.6",
    "mujoco==3.17.0",
    "mujoco-mjx==3.17.0",
    "optax==0.2.9",
    "orbax-checkpoint==0.12.13",
    "ml-collections==1.1.0",
    "chex==0.1.92",
    "numpy>=2.0,<3",
    "absl-py>=2.0",
    "tqdm>=4.66",
    "matplotlib>=3.8",
    "tensorboardX>=2.6",
]

EXTRAS = {
    # onnx in the tests too: tests/test_deploy.py checks the ONNX graph of a bundle
    "test": ["pytest>=8.0", "pytest-xdist>=3.5", "onnx>=1.16", "onnxruntime>=1.18"],
    "render": ["mediapy>=1.2", "imageio>=2.34", "imageio-ffmpeg>=0.5"],
    "bench": [],
    # mcarl/deploy_onnx.py: a deploy bundle's policy as an ONNX graph (onnx builds it,
    # onnxruntime checks it against the JAX policy's recorded actions)
    "onnx": ["onnx>=1.16", "onnxruntime>=1.18"],
}
EXTRAS["all"] = sorted({d for v in EXTRAS.values() for d in v})

setup(
    name="mcarl",
    version="0.1.0",
    description="Morphology-Control-Aware RL for quadruped locomotion, in JAX/MJX",
    python_requires=">=3.10,<3.13",
    packages=find_packages(include=["mcarl", "mcarl.*"]),
    package_data={"mcarl": ["systems/assets/*.xml"]},
    install_requires=CORE,
    extras_require=EXTRAS,
)
