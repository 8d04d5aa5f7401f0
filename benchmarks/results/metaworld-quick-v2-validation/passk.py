import sys, warnings, numpy as np, time
warnings.filterwarnings("ignore")
from sva_gym.adapters.experts import metaworld_expert
from sva_gym.adapters.metaworld import make_metaworld
from sva_gym.evaluate import pass_at_k_table
tasks = sys.argv[1].split(","); sigmas=[float(x) for x in sys.argv[2].split(",")]
for t in tasks:
    np.random.seed(0); env = make_metaworld(t)
    for sg in sigmas:
        t0=time.time()
        pol = metaworld_expert(t, sigma=sg, chunk=5, noise="chunk", seed=0)
        pk = pass_at_k_table(env, pol, range(6), rollouts=2, task=t)
        c = pk.successes[t]
        print(t, sg, "pass@1", sum(c.values())/12, dict(c), f"{time.time()-t0:.0f}s", flush=True)
