"""Which model a result belongs to: a checkpoint's hash or a plugin's version, its card, its training tasks."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any

from badwam_bench import registry
from badwam_bench.errors import BadInputError
from badwam_bench.models import SHIPPED, load_wam


def _plugin_model(name: str) -> Any | None:
    """The loaded model of a plugin entry point ``name`` (not a shipped WAM or a checkpoint path), else None."""
    if name in SHIPPED or name not in registry.available("model"):
        return None
    return cached_model(load_wam, name)


def model_id(name: str) -> str:
    """A model's name plus the hash of its checkpoint file, so retrained weights never alias results.

    A plugin model is identified by its distribution and version, plus its own ``identity`` string
    (e.g. a weights hash) when it has one.
    """
    from badwam_bench.models import CHECKPOINT_DIR

    plugin = _plugin_model(name)
    if plugin is not None:
        source = registry.available("model")[name].rsplit("[", 1)[-1].rstrip("]").replace(" ", "-")
        own = getattr(plugin, "identity", None)
        return f"{name}@{source}" + (f"+{own}" if isinstance(own, str) and own else "")
    path = CHECKPOINT_DIR / f"{name}.safetensors" if name in SHIPPED else Path(name)
    if not path.exists():
        return f"{name}@missing"
    stat = path.stat()
    return f"{name}@{_digest(path.resolve(), stat.st_mtime_ns, stat.st_size)}"


def card_of(name: str) -> dict | None:
    """A model's card: the JSON beside its checkpoint, or a plugin's ``card`` (None without one).

    A card that exists but cannot be read as a JSON object is an error, not a missing card: the card
    says which tasks the model was trained on, and the untrained-task refusal depends on it.
    """
    from badwam_bench.models import CHECKPOINT_DIR

    plugin = _plugin_model(name)
    if plugin is not None:
        card = getattr(plugin, "card", None)
        return card if isinstance(card, dict) else None
    path = CHECKPOINT_DIR / f"{name}.json" if name in SHIPPED else Path(name).with_suffix(".json")
    if not path.exists():
        return None
    try:
        card = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BadInputError(f"model card {path} is unreadable ({type(exc).__name__}: {str(exc).splitlines()[0]}); "
                            f"fix it, or remove it to run without a card") from None
    if not isinstance(card, dict):
        raise BadInputError(f"model card {path} holds a {type(card).__name__}, not a JSON object; fix it or remove it")
    return card


def training_tasks(name: str) -> list[str] | None:
    """The tasks a model was trained on, from its card (None without)."""
    tasks = (card_of(name) or {}).get("tasks")
    return list(tasks) if isinstance(tasks, list) else None


@lru_cache(maxsize=64)
def _digest(path: Path, mtime_ns: int, size: int) -> str:
    """A checkpoint's content hash, computed once per file version (keyed by its modification time and size)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()[:12]


_MODELS: dict[tuple[Any, str], Any] = {}


def cached_model(loader: Callable[[str], Any], name: str) -> Any:
    """``loader(name)``, loaded once per process: a worker runs many jobs of the same model."""
    if (loader, name) not in _MODELS:
        _MODELS[(loader, name)] = loader(name)
    return _MODELS[(loader, name)]
