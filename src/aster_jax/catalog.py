"""Names that the command line shows in its help, in a module without jax, so that
``aster-jax --help`` does not import the numerical stack (``tracks`` re-exports them)."""

NAMED_TRACKS = ("ribbon", "croissant", "multi_heading", "single_loop", "double_loops")
"""The named tracks of ``tracks.named_track`` (Table II's three, and two loop tracks)."""
