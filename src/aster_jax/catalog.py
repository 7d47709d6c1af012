"""Names that the command line shows in its help, in a module without jax, so that
``aster-jax --help`` does not import the numerical stack (``tracks`` re-exports them)."""

NAMED_TRACKS = ("ribbon", "croissant", "multi_heading", "single_loop", "double_loops")
"""The named tracks of ``tracks.named_track`` (Table II's three, and two loop tracks)."""


def unknown_track(spec: str):
    """The one-line complaint about ``--track spec`` when it is neither ``random``, a named
    track nor an existing path, else None (checked by the command line before jax is imported)."""
    import os

    if spec == "random" or spec.lower().replace("-", "_").replace(" ", "_") in NAMED_TRACKS or os.path.exists(spec):
        return None
    return (f"--track {spec!r}: not a named track ({', '.join(NAMED_TRACKS)}), not an existing JSON file, "
            f"and not 'random'")
