"""sva-gym: Search, Value, Act for frozen policies in Gymnasium envs."""
from sva_gym.dataset import Sample, ValueDataset
from sva_gym.snapshot import check_restore, restore, snapshot
from sva_gym.wrapper import SearchWrapper
