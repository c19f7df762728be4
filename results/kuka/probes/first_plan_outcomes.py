"""What a KUKA Diffuser's first plans do when executed: where the arm is when a flag turns on, where the carried
block ends up against the nearest other block, and whether a block got stacked.

    python results/kuka/probes/first_plan_outcomes.py CHECKPOINT [--episodes 20] [--sampler ddim] [--steps 10]

Per episode of evaluation seed 0 (the evaluation's own block angles): the block whose planned flag first passes 0.5
(the controller's threshold), the plan row of that attach, the distance from the end-effector point to that block
when it is attached (the controller attaches at any distance), the row of the release, the carried block's final
horizontal distance to the nearest other block and its height above that block, and the stacking value after the
plan (0..3). A summary line closes the table. Outputs beside this file: ``*-first-plan-outcomes.txt``.
"""

import numpy as np
from _first_plans import first_plans

from rediffuser.envs.kuka import FLAG_INDICES, block_columns

args, batch, plans = first_plans(__doc__.splitlines()[0], episodes=20)
rows = []
print("episode  block  attach_row  ee_to_block_m  release_row  final_dxy_m  final_dz_m  value")
for k, (plan, scene) in enumerate(zip(plans, batch.scenes, strict=True)):
    states = plan.observations
    flags = states[:, list(FLAG_INDICES)] > 0.5
    gripped = np.flatnonzero(flags.any(0))
    block = int(gripped[np.argmin([np.argmax(flags[:, i]) for i in gripped])]) if len(gripped) else -1
    attach_row = int(np.argmax(flags[:, block])) if block >= 0 else -1
    release_row, ee_distance, value = -1, float("nan"), 0
    for t in range(1, len(states)):
        value = scene.execute(states[t])
        if t == attach_row:
            ee_distance = float(np.linalg.norm(scene.end_effector()[0] - scene.state()[block_columns(block)[0]]))
        if block >= 0 and t > attach_row and release_row < 0 and not flags[t, block]:
            release_row = t
    final = scene.state()
    dxy = dz = float("nan")
    if block >= 0:
        carried = final[block_columns(block)[0]]
        others = [final[block_columns(i)[0]] for i in range(4) if i != block]
        nearest = min(others, key=lambda p: np.linalg.norm(p[:2] - carried[:2]))
        dxy, dz = float(np.linalg.norm(nearest[:2] - carried[:2])), float(carried[2] - nearest[2])
    value = scene.tracker.value
    rows.append((block >= 0, ee_distance, dxy, dz, value))
    print(f"{k:7d}  {block:5d}  {attach_row:10d}  {ee_distance:13.3f}  {release_row:11d}  {dxy:11.3f}  {dz:10.3f}  "
          f"{value:5d}")  # fmt: skip
gripped = [r for r in rows if r[0]]
print(
    f"gripped {len(gripped)} / {len(rows)}; end effector within 5 cm of the block at the attach: "
    f"{sum(r[1] < 0.05 for r in gripped)}; carried block within 0.2 m of another at the end: "
    f"{sum(r[2] < 0.2 for r in gripped)}; of those more than 0.05 m higher: "
    f"{sum(r[2] < 0.2 and r[3] > 0.05 for r in gripped)}; stacked (value > 0): {sum(r[4] > 0 for r in rows)}"
)
batch.close()
