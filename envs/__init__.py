"""Environments as unbatched pure functions (gymnax / mujoco_playground style), batched by `vmap`."""
