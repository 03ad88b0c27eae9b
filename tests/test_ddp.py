"""Data-parallel training on the CPU: `mlfst train` with trainer.strategy=ddp over 2 processes
(gloo), in a temp project of synthetic flights; real Lightning launch, real MLflow store."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import pytorch_lightning as pl
from mlflow.tracking import MlflowClient
from torch.utils.data import Dataset

from helpers import run_in
from mlfst.data.batches import WindowDataModule, batch_loader
from mlfst.model.module import load_model
from synthetic import write_dataset

ROOT = Path(__file__).resolve().parents[1]
TINY = ["model.hidden=16", "model.layers=1", "model.head_hidden=8", "model.state_hidden=8",
        "train.max_epochs=2", "train.batch_size=64", "train.patience=5", "train.num_threads=1",
        "windows.stride_train=4", "windows.stride_val=2"]


class _Windows(Dataset):
    def __len__(self) -> int:
        return 1001

    def __getitem__(self, windows: list[int]) -> list[int]:
        return list(windows)


@pytest.mark.parametrize("world", [2, 3])
def test_ranks_share_the_batches_of_an_epoch_evenly_and_disjointly(world: int) -> None:
    ds = _Windows()
    train = [[list(b) for b in batch_loader(ds, 64, shuffle=True, seed=1, rank=r, world=world)]
             for r in range(world)]
    assert len({len(t) for t in train}) == 1  # as many steps on every rank
    seen = [w for t in train for b in t for w in b]
    assert len(seen) == len(set(seen)) and len(train[0]) == (1001 // 64) // world
    # one process: the whole shuffled epoch as before
    assert len(list(batch_loader(ds, 64, shuffle=True, seed=1))) == 1001 // 64
    val = [w for r in range(world) for b in batch_loader(ds, 100, shuffle=False, rank=r,
                                                         world=world) for w in b]
    assert sorted(val) == list(range(1001))  # every validation window once
    with pytest.raises(ValueError, match="cannot be shared by 20 DDP processes"):
        batch_loader(ds, 64, shuffle=True, rank=0, world=20)


@pytest.mark.slow
def test_ddp_on_two_cpu_processes_gives_one_run_one_checkpoint_and_whole_set_metrics(
        tmp_path: Path) -> None:
    root = tmp_path / "project"
    root.mkdir()
    shutil.copytree(ROOT / "conf", root / "conf")
    shutil.copy(ROOT / "dvc.yaml", root / "dvc.yaml")
    write_dataset(root / "data" / "raw", n_flights=5)
    run_in(["mlfst", "params", *TINY, "trainer.devices=2", "trainer.strategy=ddp"], root)
    for stage in ("prepare", "label", "split", "windows"):
        run_in(["mlfst", stage], root)
    log = run_in(["mlfst", "train"], root)
    assert "Initializing distributed: GLOBAL_RANK: 1, MEMBER: 2/2" in log.stdout + log.stderr

    info = json.loads((root / "models/train.json").read_text())
    assert info["world_size"] == 2
    # one checkpoint: rank 1 wrote none of its own (no best-v1.ckpt), and one model that loads
    assert sorted(p.name for p in (root / "checkpoints").iterdir()) == ["best.ckpt",
                                                                        "last.ckpt"]
    assert sorted(p.name for p in (root / "models").iterdir()) == ["model.ckpt", "train.json"]
    module = load_model(root / "models/model.ckpt")
    assert module.hparams.hs == 30

    client = MlflowClient(f"sqlite:///{root / 'mlflow.db'}")
    (run,) = client.search_runs([client.get_experiment_by_name("mlfst").experiment_id])
    assert run.info.run_id == info["mlflow_run_id"] and run.info.status == "FINISHED"
    assert len(client.get_metric_history(run.info.run_id, "val/loss")) == 2  # once per epoch

    # the validation figures are those of the whole validation set, not of rank 0's half:
    # the last epoch's, again with last.ckpt's weights in one process
    last = load_model(root / "checkpoints/last.ckpt")
    hp = last.hparams
    dm = WindowDataModule(root / "data/windows", hp.ws, hp.hs, hp.hz, 64, hp.target,
                          ahead_steps=last.ahead_steps)
    trainer = pl.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
                         enable_model_summary=False)
    (whole,) = trainer.validate(last, datamodule=dm, verbose=False)
    for key in ("val/loss", "val/fde_1s_m", "val/fde_3s_m", "val/ade_m", "val/f1_macro"):
        assert info["val"][key] == pytest.approx(whole[key], rel=1e-4), key
