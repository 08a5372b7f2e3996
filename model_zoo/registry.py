"""The models of the zoo: a plain dict of builders, ``MODELS = {"dgcan": dgcan, ...}``.

Each builder is a keyword-only function returning a ``torch.nn.Module`` that follows
:class:`model_zoo.api.GraspModel`; its keyword arguments are the recipe's ``[model]`` options.
The entries here import their module on first call, so ``import model_zoo.registry`` (and
``graspnet-planar zoo list``) stays light and a model whose module is missing is reported, not
fatal. Ablations are recipes (``model_zoo/configs``), not builders.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from graspnet_planar.errors import ConfigError

if TYPE_CHECKING:
    import torch

    from model_zoo.config import ModelConfig, ZooConfig

__all__ = ["MODELS", "LazyBuilder", "build_model", "builder_options", "describe", "get_builder"]


class LazyBuilder:
    """A builder that lives in ``module.attr``, imported when first called or inspected.

    ``inspect.signature`` of a lazy builder is the real builder's, so recipes are checked against
    the real keyword-only arguments.
    """

    def __init__(self, module: str, attr: str, description: str) -> None:
        self.module, self.attr, self.description = module, attr, description
        self._builder: Callable[..., Any] | None = None

    def load(self) -> Callable[..., Any]:
        """The real builder.

        Raises
        ------
        ConfigError
            The module (or the function in it) is not there, or its dependencies are missing.
        """
        if self._builder is None:
            try:
                module = importlib.import_module(self.module)
            except ImportError as exc:
                raise ConfigError(f"model builder {self.module}.{self.attr} cannot be imported: {exc}") from exc
            builder = getattr(module, self.attr, None)
            if not callable(builder):
                raise ConfigError(f"model builder {self.module}.{self.attr} does not exist")
            self._builder = builder
        return self._builder

    @property
    def __signature__(self) -> inspect.Signature:  # read by inspect.signature
        return inspect.signature(self.load())

    def __call__(self, **options: Any) -> Any:
        return self.load()(**options)

    def __repr__(self) -> str:
        return f"LazyBuilder({self.module}.{self.attr})"


#: Registry name → builder. A test or a user may add an entry (any keyword-only callable).
MODELS: dict[str, Callable[..., Any]] = {
    "dgcan": LazyBuilder(
        "model_zoo.dgcan", "dgcan", "DGCAN: two-stream ResNet, LCA fusion, GPN + GRoI head with grasp depth"
    ),
    "chu": LazyBuilder("model_zoo.baselines.chu", "chu", "Chu et al. 2018: two-stage, RGD input, 19 angle classes"),
    "ggcnn2": LazyBuilder(
        "model_zoo.baselines.ggcnn2", "ggcnn2", "GG-CNN2: dense Q/angle/width maps, depth from centre + offset"
    ),
    "grconvnet": LazyBuilder(
        "model_zoo.baselines.grconvnet", "grconvnet", "GR-ConvNet: residual RGB-D dense maps, peak detection"
    ),
}


def describe(name: str) -> str:
    """One line about a registered model."""
    builder = get_builder(name, load=False)
    if isinstance(builder, LazyBuilder):
        return builder.description
    doc = inspect.getdoc(builder) or ""
    return doc.splitlines()[0] if doc else ""


def get_builder(name: str, *, load: bool = True) -> Callable[..., Any]:
    """The builder registered as ``name`` (imported unless ``load=False``).

    Raises
    ------
    ConfigError
        Unknown name (with the known names), or a builder that cannot be imported.
    """
    try:
        builder = MODELS[name]
    except KeyError:
        import difflib

        close = difflib.get_close_matches(name, list(MODELS), n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise ConfigError(f"unknown model {name!r}; {hint}known models: {', '.join(sorted(MODELS))}") from None
    if load and isinstance(builder, LazyBuilder):
        builder.load()
    return builder


def builder_options(name: str) -> dict[str, Any] | None:
    """``{option: default}`` of a builder's keyword-only arguments (default ``None`` where it has none);
    ``None`` when the builder also takes ``**kwargs`` (any option is accepted)."""
    params = inspect.signature(get_builder(name)).parameters.values()
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        return None
    return {
        p.name: (None if p.default is inspect.Parameter.empty else p.default)
        for p in params
        if p.kind is inspect.Parameter.KEYWORD_ONLY
    }


def build_model(config: ZooConfig | ModelConfig | Mapping[str, Any]) -> torch.nn.Module:
    """The model a recipe names, built with its options (``model_zoo.api`` protocol checked).

    Parameters
    ----------
    config : ZooConfig, ModelConfig or mapping
        A recipe, its ``[model]`` part, or ``{"name": ..., **options}``.

    Raises
    ------
    ConfigError
        Unknown model, a builder that rejects the options, or an object that is not a zoo model.
    """
    import torch

    model_cfg = getattr(config, "model", config)
    if isinstance(model_cfg, Mapping):
        options = dict(model_cfg)
        name = options.pop("name", None)
        if not isinstance(name, str):
            raise ConfigError(f"model config needs a 'name', got {dict(model_cfg)!r}")
    else:
        name, options = model_cfg.name, dict(model_cfg.options)  # type: ignore[union-attr]  # a ModelConfig
    builder = get_builder(name)
    try:
        model = builder(**options)
    except TypeError as exc:
        raise ConfigError(f"model {name!r} rejects its options {sorted(options)}: {exc}") from exc
    if not isinstance(model, torch.nn.Module) or not callable(getattr(model, "predict", None)):
        raise ConfigError(f"builder of {name!r} returned {type(model).__name__}, not a zoo model (nn.Module + predict)")
    if not getattr(model, "name", None):
        model.name = name
    return model
