"""The committed params.yaml is exactly what conf/ composes to, and experiments compose."""

from __future__ import annotations

from pathlib import Path

import yaml

from mlfst.config import compose_config, to_params_yaml

ROOT = Path(__file__).resolve().parents[1]


def test_committed_params_yaml_matches_a_fresh_composition_of_conf() -> None:
    fresh = to_params_yaml(compose_config(conf_dir=ROOT / "conf"))
    committed = (ROOT / "params.yaml").read_text()
    assert committed == fresh, "params.yaml is stale: run `make params` and commit it"


def test_params_yaml_is_the_file_dvcs_own_hydra_composition_writes(tmp_path: Path) -> None:
    """`dvc exp run -S ...` rewrites params.yaml itself (.dvc/config [hydra]): byte for byte
    what `mlfst params` writes, so an experiment's params.yaml differs only in what it set."""
    import configparser

    from dvc.utils.hydra import compose_and_dump

    hydra = configparser.ConfigParser()
    hydra.read(ROOT / ".dvc" / "config")
    assert hydra["hydra"]["enabled"] == "true"
    conf = ROOT / hydra["hydra"]["config_dir"]
    for overrides in ([], ["evaluate.bootstrap=100", "experiment=paper"]):
        out = tmp_path / "params.yaml"
        compose_and_dump(out, str(conf), None, hydra["hydra"]["config_name"], str(ROOT),
                         overrides)
        assert out.read_text() == to_params_yaml(compose_config(overrides, conf_dir=conf))


def test_paper_experiment_overlays_the_papers_protocol() -> None:
    cfg = compose_config(["experiment=paper"], conf_dir=ROOT / "conf")
    assert cfg.train.lr == 1e-4
    assert cfg.train.batch_size == 64
    assert cfg.train.max_epochs == 100
    assert cfg.windows.stride_train == 1
    # the paper's experiment trains the paper's network (model=paper)
    assert cfg.model.arch == "paper"
    assert (cfg.model.lstm1, cfg.model.lstm2, cfg.model.head_hidden) == (256, 128, 64)
    assert cfg.model.traj_head == "time_distributed"


def test_model_paper_is_the_papers_architecture_and_the_default_is_the_window_model() -> None:
    paper = compose_config(["model=paper"], conf_dir=ROOT / "conf").model
    assert paper.arch == "paper" and paper.traj_head == "time_distributed"
    assert (paper.lstm1, paper.lstm2, paper.head_hidden) == (256, 128, 64)
    assert compose_config(conf_dir=ROOT / "conf").model.arch == "window"


def test_conf_has_no_interpolations_that_dvc_would_bake_in() -> None:
    for path in (ROOT / "conf").rglob("*.yaml"):
        text = path.read_text()
        for forbidden in ("${hydra:", "${oc.env:", "${now:"):
            assert forbidden not in text, f"{path} uses {forbidden}"


def test_params_yaml_is_plain_yaml_with_every_stage_section() -> None:
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    for section in ("data", "labels", "split", "windows", "model", "train", "trainer", "evaluate",
                    "seed"):
        assert section in params
