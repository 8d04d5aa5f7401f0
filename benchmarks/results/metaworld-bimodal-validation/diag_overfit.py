import time, numpy as np, warnings
warnings.filterwarnings("ignore")
from sva_gym.dataset import ValueDataset
from sva_gym.evaluate import advantage_targets, pairwise_accuracy
from sva_gym.preference import PreferenceScorer, preference_pairs
from sva_gym.qmodel import QModel
ds = ValueDataset.load("/tmp/ds12_assembly-v3")
adv = advantage_targets(ds)
print("samples", len(ds), "adv", len(adv), "pairs ds", len(preference_pairs(ds)), "pairs adv", len(preference_pairs(adv)))
tr, va = ds.split("episode", (10, 2), shuffle=False)
tra, vaa = advantage_targets(tr), advantage_targets(va)
def rep(name, m):
    print(f"{name:28s} train {pairwise_accuracy(m, tr)[0]:.3f} val(2 eps) {pairwise_accuracy(m, va)[0]:.3f}", flush=True)
rep("preference", PreferenceScorer().fit(tr))
Q = {"progress": False, "epochs": 30, "rank_loss_weight": 1.0, "val_fraction": 0.0}
Q1 = {**Q, "num_heads": 1, "dropout": 0.0, "bootstrap": False}
rep("q raw rankonly 1head", QModel(**Q1, value_loss_weight=0.0).fit(tra))
rep("q raw rankonly 1head e20 hh128", QModel(**{**Q1, "epochs": 20, "head_hidden": 128}, value_loss_weight=0.0).fit(tra))
rep("q raw rank+value", QModel(**Q).fit(tra))
rep("q raw value only", QModel(progress=False, epochs=30, val_fraction=0.0).fit(tra))
