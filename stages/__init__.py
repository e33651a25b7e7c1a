"""The pipeline's stages, one Typer command each (``mvp <stage>``)."""

from pipeline.isa import pin_isa

# before any stage module imports numpy, torch or mujoco: they read it when they load
pin_isa()
