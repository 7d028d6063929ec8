"""The ``export`` stage (:mod:`.stage`: mesh, points with their ``synthetic`` flag, report) and the preview
images (:mod:`.preview`)."""

from .stage import MESH_FORMATS, Export

__all__ = ["Export", "MESH_FORMATS"]
