"""Do the demonstrations agree with the scene? The end effector against the block at every attach.

    python results/kuka/probes/demo_attach_check.py [--dataset PATH] [--demos 12]

For the first demonstrations: the row where a flag first turns on, the end-effector point computed from that row's
joints (forward kinematics in the scene), the block's recorded position there and at row 0, and their distance (the
expert attaches at the block's top: 0.03 m above its centre).
"""

import argparse
from pathlib import Path

import h5py
import numpy as np

from rediffuser.envs.kuka import FLAG_INDICES, KukaScene, block_columns

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--dataset", default=str(Path.home() / ".cache/rediffuser/datasets/kuka-stacking-n4000-s0.hdf5"))
parser.add_argument("--demos", type=int, default=12)
args = parser.parse_args()
with h5py.File(args.dataset) as file:
    ends = np.flatnonzero(file["timeouts"][:])[: args.demos]
    observations = file["observations"][: ends[-1] + 1]
starts = np.r_[0, ends[:-1] + 1]
scene = KukaScene()
scene.reset(np.random.default_rng(0))
for start, end in zip(starts, ends, strict=True):
    demo = observations[start : end + 1]
    flags = demo[:, list(FLAG_INDICES)] > 0.5
    block = int(np.flatnonzero(flags.any(0))[0])
    row = int(np.argmax(flags[:, block]))
    for joint in range(7):
        scene._call("resetJointState", scene.arm, joint, float(demo[row, joint]))
    effector = scene.end_effector()[0]
    position, first = demo[row][block_columns(block)[0]], demo[0][block_columns(block)[0]]
    distance = np.linalg.norm(effector - position)
    print(f"block {block} attach row {row:3d} end effector {np.round(effector, 3)} block {np.round(position, 3)} "
          f"(row 0 {np.round(first, 3)}) distance {distance:.3f}")  # fmt: skip
scene.close()
