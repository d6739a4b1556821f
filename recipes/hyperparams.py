"""``recipes/ppo.yml`` -> the hyperparameters ``train.py`` uses: one source for train.py and
rl-zoo3.

:func:`load` returns the entry of one env id with rl-zoo3's strings turned into values
(``policy_kwargs`` and ``normalize`` are ``dict(...)`` expressions, read here with a small
literal-only parser instead of ``eval``; ``nn.ELU`` stays the name ``"ELU"``), the
``LearningRateCallback`` arguments of its ``callback`` list, and train.py's own section
``x-train-py`` (keys rl-zoo3 has no place for, and the batched env's ``n_envs`` / paper
``batch_size``).
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any

PPO_YML = Path(__file__).resolve().with_name("ppo.yml")
RECIPE_KEY = "x-train-py"
LR_CALLBACK = "recipes.sb3_extras.LearningRateCallback"
# rl-zoo3 keys that are not PPO constructor arguments
ZOO_KEYS = ("policy", "n_envs", "n_timesteps", "normalize", "monitor_kwargs", "callback",
            "policy_kwargs", "env_kwargs", "env_wrapper", "frame_stack", "vec_env_wrapper")


def _literal(node: ast.AST) -> Any:
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" \
            and not node.args:
        return {kw.arg: _literal(kw.value) for kw in node.keywords}
    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
            and node.value.id == "nn":
        return node.attr  # torch.nn class name, resolved by train.build_model
    if isinstance(node, ast.List | ast.Tuple):
        return [_literal(e) for e in node.elts]
    return ast.literal_eval(node)


def parse_dict_call(text: str) -> dict[str, Any]:
    """``"dict(a=1, b=dict(c=[2]), f=nn.ELU)"`` -> ``{"a": 1, "b": {"c": [2]}, "f": "ELU"}``."""
    value = _literal(ast.parse(text.strip(), mode="eval").body)
    if not isinstance(value, dict):
        raise ValueError(f"expected a dict(...) expression, got {text!r}")
    return value


def read(path: Path | None = None) -> dict[str, Any]:
    import yaml

    return yaml.safe_load(Path(path or PPO_YML).read_text())


def load(env_id: str, path: Path | None = None) -> dict[str, Any]:
    """The hyperparameters of ``env_id`` (see the module docstring); KeyError if it has none."""
    path = Path(path or PPO_YML)
    conf = read(path)
    entry = dict(conf[env_id])
    recipe = dict(conf.get(RECIPE_KEY, {}))
    lr = {}
    for item in entry.get("callback", []):
        if isinstance(item, dict) and LR_CALLBACK in item:
            lr = dict(item[LR_CALLBACK])
    ppo = {k: v for k, v in entry.items() if k not in ZOO_KEYS}
    return {
        "ppo": ppo,
        "policy_kwargs": parse_dict_call(entry["policy_kwargs"]),
        "normalize": parse_dict_call(entry["normalize"]) if isinstance(
            entry.get("normalize"), str) else {"norm_obs": True, "norm_reward": True},
        "lr_schedule": lr,
        "n_timesteps": int(float(entry.get("n_timesteps", 1e6))),
        "recipe": recipe,
        "source": str(path),
    }
