"""A tiny TD3 really learns: on Pendulum-v1 the deterministic policy beats the random one by far."""

from qshaping.config import EvalConfig, RunConfig, TD3Config
from qshaping.run import Trainer, read_metrics


def test_tiny_td3_learns_pendulum(tmp_path):
    cfg = RunConfig(task="Pendulum-v1", steps=6000, seed=0,
                    td3=TD3Config(hidden=(64, 64), batch_size=128, learning_starts=1000),
                    eval=EvalConfig(every=3000, episodes=5))
    Trainer.create(cfg, tmp_path / "r").train()
    rows = read_metrics(tmp_path / "r")
    # A random policy scores about -1200 on Pendulum; a swing-up controller about -150.
    assert float(rows[-1]["return_mean"]) > -400, rows
