"""The model layer: find MJCF files, compile them with MjSpec, profiles, variants, the muscle equations."""

from mshuman.models.loading import LoadedModel, load_model
from mshuman.models.profile import Profile, derive_profile
from mshuman.models.registry import KNOWN_MODELS, ModelSource, list_models, resolve

__all__ = [
    "KNOWN_MODELS", "LoadedModel", "ModelSource", "Profile", "derive_profile", "list_models",
    "load_model", "resolve",
]
