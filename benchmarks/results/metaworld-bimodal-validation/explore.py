"""pass@1 of the bimodal noisy expert per task, bias size and mode weight (search seeds only)."""
import sys, time, warnings
import numpy as np
warnings.filterwarnings("ignore")
from sva_gym import GaussianPolicy, MixturePolicy
from sva_gym.adapters.metaworld import make_metaworld
from sva_gym.evaluate import pass_at_k_table
import metaworld.policies as P

tasks = sys.argv[1].split(",")
configs = [tuple(float(v) for v in c.split(":")) for c in sys.argv[2].split(",")]  # bias:wbias:sigma
for t in tasks:
    np.random.seed(0); env = make_metaworld(t)
    expert = P.ENV_POLICY_MAP[t]()
    for b, wb, sg in configs:
        t0 = time.time()
        bias = np.array([b, b, 0.0, 0.0])
        good = GaussianPolicy(expert.get_action, sigma=sg, chunk=5, noise="chunk", low=-1, high=1)
        bad = GaussianPolicy(lambda o: expert.get_action(o) + bias, sigma=sg, chunk=5, noise="chunk", low=-1, high=1)
        pol = MixturePolicy([good, bad], [1 - wb, wb], seed=0)
        pk = pass_at_k_table(env, pol, range(6), rollouts=2, task=t)
        c = pk.successes[t]
        print(t, f"bias={b} w_bias={wb} sigma={sg}", "pass@1", round(sum(c.values()) / 12, 2), dict(c),
              f"{time.time() - t0:.0f}s", flush=True)
