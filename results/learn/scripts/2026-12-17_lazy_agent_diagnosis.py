"""Diagnose a plateau: train (or load) one bench-learn individual, then play the mode policy on the validation games
and probe the critic in 'doubled' states (two agents on one food, another food empty).

usage: python THIS.py SEED UPDATES OUT.pt [k=v ...]  (trains as bench learn does, saves a checkpoint, analyses)
       python THIS.py SEED 0 IN.pt [k=v ...]        (loads the checkpoint, analyses)
"""

import sys

import torch

from edpc_ray.bench.learn import VALIDATION_SEED, parse_overrides, with_decay
from edpc_ray.config import IndividualConfig, LearnerConfig
from edpc_ray.envs.food_collection import FoodCollection, GameConfig
from edpc_ray.individual import Individual

torch.set_num_threads(1)
seed, updates, path = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
over = parse_overrides(sys.argv[4:])
n = 3
learner = with_decay(LearnerConfig(**over), 10000, over)
ind = Individual(GameConfig(n_agents=n, noise_rate=3.0), learner, IndividualConfig(n_envs=32), seed=seed)
if updates:
    while ind.updates < updates:
        ind.train(640)
    torch.save(ind.checkpoint(), path)
else:
    ind.restore(torch.load(path, weights_only=False))
print("updates", ind.updates)
L = ind.learner
B = 256
games = FoodCollection(ind.game, B, seed=VALIDATION_SEED, device=ind.device, check=False)
obs = games.reset()
occ_t, dbl_t = [], []
probe = {"n": 0, "q_to_empty": 0, "pi_to_empty": 0, "q_is_pi": 0, "q_stay_like": 0}
tot = 0.0
for t in range(25):
    st = games.state
    a = L.mode_actions(obs)  # [B, N, 5]
    d = torch.cdist(st.agent_pos, st.food_pos)  # [B, N, L]
    on = d < 0.08
    occupied = on.any(1)  # [B, L]
    per_food = on.sum(1)  # agents on each food
    occ_t.append(occupied.float().sum(1).mean().item())
    dbl_t.append((per_food >= 2).any(1).float().mean().item())
    if t >= 10:
        # doubled agents: on a food with another agent while some food is empty
        empty = ~occupied  # [B, L]
        shared = (on & (per_food >= 2).unsqueeze(1)).any(2)  # [B, N]
        cand = shared & empty.any(1, keepdim=True)
        if cand.any():
            with torch.no_grad():
                q = L.critic.own_action_values(obs, a, L.owner_agents).float()  # [N, B, 5]
            q = q.permute(1, 0, 2)  # [B, N, 5]
            # direction to the nearest empty food: the axis action most reducing distance
            de = d.masked_fill(~empty.unsqueeze(1), 1e9)
            tgt = st.food_pos.gather(1, de.argmin(2, keepdim=True).expand(-1, -1, 2))  # [B, N, 2]
            delta = tgt - st.agent_pos
            moves = torch.tensor([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], dtype=delta.dtype)
            toward = (delta.unsqueeze(2) * moves).sum(-1).argmax(-1)  # [B, N]
            qa, pa = q.argmax(-1), a.argmax(-1)
            m = cand
            probe["n"] += int(m.sum())
            probe["q_to_empty"] += int(((qa == toward) & m).sum())
            probe["pi_to_empty"] += int(((pa == toward) & m).sum())
            probe["q_is_pi"] += int(((qa == pa) & m).sum())
            gap = q.gather(2, toward.unsqueeze(2)).squeeze(2) - q.max(2).values
            probe.setdefault("gap_sum", 0.0)
            probe["gap_sum"] += float((gap * m).sum())
    out = games.step(a)
    tot += out.true_reward.mean().item()
    obs = out.obs
print("mode score per agent", round(tot, 1))
print("foods occupied by step:", " ".join(f"{x:.2f}" for x in occ_t))
print("games with a shared food by step:", " ".join(f"{x:.2f}" for x in dbl_t))
fin = on.any(1).float().sum(1)
print("final occupied count distribution:", [round(float((fin == k).float().mean()), 3) for k in range(n + 1)])
p = probe
if p["n"]:
    print(
        f"doubled agents (t>=10, a food empty): {p['n']}; "
        f"argmax Q toward the empty food {p['q_to_empty'] / p['n']:.2f}, "
        f"policy toward it {p['pi_to_empty'] / p['n']:.2f}, argmax Q == policy {p['q_is_pi'] / p['n']:.2f}, "
        f"mean Q(toward) - max Q {p['gap_sum'] / p['n']:.3f}"
    )
# the agents on no food at the episode's end
st = games.state
d = torch.cdist(st.agent_pos, st.food_pos)
on = d < 0.08
occupied = on.any(1)
off = ~on.any(2)  # [B, N]
nearest = d.argmin(2)  # [B, N]
near_occ = occupied.gather(1, nearest)
d_near = d.min(2).values
d_empty = d.masked_fill(occupied.unsqueeze(1), 1e9).min(2).values
speed = st.agent_vel.norm(dim=-1)
aa = torch.cdist(st.agent_pos, st.agent_pos) + torch.eye(n) * 9
m = off
print(
    f"agents off food at the end: {int(m.sum())} of {m.numel()}; their nearest food occupied by another: "
    f"{float(near_occ[m].float().mean()):.2f}; dist to nearest food {float(d_near[m].mean()):.3f} "
    f"(median {float(d_near[m].median()):.3f}); "
    f"to nearest empty food {float(d_empty[m][d_empty[m] < 1e8].mean()):.3f}; "
    f"speed {float(speed[m].mean()):.3f}; nearest other agent {float(aa.min(2).values[m].mean()):.3f}"
)
hist = torch.histc(d_near[m], bins=10, min=0, max=1.0)
print("histogram of their nearest-food distance (0-1 by 0.1):", hist.int().tolist())
wall = (st.agent_pos.abs() > 0.98).any(-1)
print(
    f"off-food agents at a wall (|x| or |y| > 0.98): {float(wall[m].float().mean()):.2f}; "
    f"all agents at a wall: {float(wall.float().mean()):.2f}"
)
print("sample off agents: pos, vel, nearest food rel, empty food rel")
idx = m.nonzero()[:8]
for b, i in idx.tolist():
    e = d[b, i].masked_fill(occupied[b], 1e9).argmin()
    print(
        f"  g{b} a{i} pos {st.agent_pos[b, i].tolist()} vel {[round(v, 2) for v in st.agent_vel[b, i].tolist()]} "
        f"nearest {[round(v, 2) for v in (st.food_pos[b, nearest[b, i]] - st.agent_pos[b, i]).tolist()]} "
        f"empty {[round(v, 2) for v in (st.food_pos[b, e] - st.agent_pos[b, i]).tolist()]}"
    )
print(
    "per agent: ends on a food",
    [round(float(x), 2) for x in on.any(2).float().mean(0)],
    "at a wall",
    [round(float(x), 2) for x in wall.float().mean(0)],
)
obs_end = games.observe()
probs = torch.softmax(L.policy(obs_end, L.owner_agents).float(), -1)  # [N, B, 5]
print("per agent mean action probs at the end (noop +x -x +y -y):")
for i in range(n):
    print("  agent", i, [round(float(x), 2) for x in probs[i].mean(0)])
with torch.no_grad():
    q = L.critic.own_action_values(obs_end, L.mode_actions(obs_end), L.owner_agents).float()  # [N, B, 5]
for i in range(n):
    print(
        "  agent",
        i,
        "mean Q per action",
        [round(float(x), 2) for x in q[i].mean(0)],
        "argmax freq",
        [round(float(x), 2) for x in torch.bincount(q[i].argmax(-1), minlength=5).float() / q.shape[1]],
    )
