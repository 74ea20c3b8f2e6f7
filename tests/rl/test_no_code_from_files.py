"""No code runs from a file a user is handed: policy_kwargs are read as data (needle_gym.rl.policy_kwargs) in a
--hp override, a hyperparameter YAML and a sweep YAML; a crafted string is refused and its marker file never
appears."""

import pytest

from needle_gym.rl.config import TrainConfig, split_hyperparams
from needle_gym.rl.policy_kwargs import parse_policy_kwargs


def _payload(marker):
    return f"dict(net_arch=[64], x=__import__('os').system('touch {marker}'))"


def test_the_zoo_forms_are_read_as_data():
    import torch

    assert parse_policy_kwargs("dict(net_arch=[64, 64], activation_fn=nn.ReLU, log_std_init=-1.0)") == {
        "net_arch": [64, 64], "activation_fn": torch.nn.ReLU, "log_std_init": -1.0}
    assert parse_policy_kwargs("{'net_arch': {'pi': [32], 'qf': [64, 64]}, 'activation_fn': torch.nn.Tanh}") == {
        "net_arch": {"pi": [32], "qf": [64, 64]}, "activation_fn": torch.nn.Tanh}
    assert parse_policy_kwargs({"net_arch": [8], "activation_fn": "ELU"})["activation_fn"] is torch.nn.ELU


@pytest.mark.parametrize("text", ["__import__('os').system('true')", "dict(a=open('x'))", "nn.Module",
                                  "dict(activation_fn=nn.ReLU.__class__)", "[1, 2]", "dict(**{'a': 1})",
                                  "1 + 1", "lambda: 0", "dict(a=torch.load)"])
def test_anything_but_data_is_refused_by_name(text):
    with pytest.raises(ValueError, match="policy_kwargs"):
        parse_policy_kwargs(text)


def test_a_crafted_hp_override_runs_nothing(tmp_path):
    marker = tmp_path / "marker"
    with pytest.raises(ValueError, match="policy_kwargs"):
        TrainConfig.build("sac", hp={"policy_kwargs": _payload(marker)}, out=str(tmp_path / "run"))
    with pytest.raises(ValueError, match="policy_kwargs"):
        split_hyperparams({"policy_kwargs": _payload(marker)})
    assert not marker.exists()


def test_a_crafted_hyperparameter_yaml_runs_nothing(tmp_path):
    marker = tmp_path / "marker"
    path = tmp_path / "hp.yml"
    path.write_text(f'NeedleSteering-v0:\n  policy_kwargs: "{_payload(marker)}"\n')
    with pytest.raises(ValueError, match="policy_kwargs"):
        TrainConfig.build("sac", hyperparams_path=str(path), out=str(tmp_path / "run"))
    assert not marker.exists()


def test_a_crafted_sweep_runs_nothing(tmp_path):
    from needle_gym.rl.sweep_spec import load_sweep

    marker = tmp_path / "marker"
    path = tmp_path / "sweep.yml"
    path.write_text("base:\n  algo: sac\n  hp:\n    policy_kwargs: \"" + _payload(marker) + "\"\n"
                    "space:\n  learning_rate: {loguniform: [1.0e-4, 1.0e-3]}\n")
    with pytest.raises(ValueError, match="policy_kwargs"):
        load_sweep(str(path))
    assert not marker.exists()
