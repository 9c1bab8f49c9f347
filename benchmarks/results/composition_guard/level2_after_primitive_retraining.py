import sys, glob, re, warnings
warnings.filterwarnings("ignore")
import torch
from sb3_hlsl import HLSL
from sb3_hlsl.envs import make_batch_env
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid
grid = torch.from_numpy(latent_grid(20, 2))
env = make_batch_env("CartPole-mod", 400, time_limit=False)
def l2(path):
    h = HLSL.load(path).policy.hierarchy
    env.seed(12345)
    b, _ = rollout(h, 2, grid, env, generator=torch.Generator().manual_seed(12345))
    return float((b.lengths >= 70).double().mean())
for run in sys.argv[1:]:
    cps = sorted(glob.glob(run + "/checkpoints/phase_*_level*.zip"))
    out = []
    prev = None
    for cp in cps:
        lv = int(re.search(r"level(\d)", cp).group(1))
        ph = int(re.search(r"phase_(\d+)", cp).group(1))
        if lv == 1 and ph > 0 and prev is not None:
            v = l2(cp)
            out.append(f"p{ph}:{prev:.2f}->{v:.2f}{' !!' if v < 0.5 * prev else ''}")
        if ph >= 1:
            prev = l2(cp)
    print(run, " ".join(out), flush=True)
