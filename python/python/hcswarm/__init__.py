"""hcswarm from Python.

- `parallel_env(task=..., agents=..., seed=..., safety=False, render_mode=None)`: a PettingZoo
  `ParallelEnv` of the bundled E-puck2 simulator; agents are named as the robots' runtimes
  name them (`robot-0`, `robot-1`, ...).
- `BatchedEnv(task, agents, num_envs=1, seed=0, safety=False)`: B environments of N robots
  stepped together over numpy arrays, with the GIL released, in the style of VMAS.
- `import_bundle(actor, out, task, name, ...)`: ONNX graphs exported by `torch.onnx.export`
  into a bundle the policy server serves, with a parity run of tract against onnxruntime.

docs/python.md in the repository documents each entry point with an example.
"""

from hcswarm._hcswarm import BatchedEnv, __version__, observation_size
from hcswarm.bundles import import_bundle
from hcswarm.pettingzoo_env import HcswarmParallelEnv, parallel_env

TASKS = ("navigation", "rendezvous", "predator-prey")

__all__ = [
    "BatchedEnv",
    "HcswarmParallelEnv",
    "TASKS",
    "__version__",
    "import_bundle",
    "observation_size",
    "parallel_env",
]
