"""jaxvl: differentiable soft-body manipulation from 3D key frames and language, in JAX.

Subpackages, in the order of the data flow (each imports only those before it):
`geom` (SDFs, EMD, grids, metrics kernels), `sim` (MLS-MPM and tools), `scene`
(objects, builders, edits), `tasks` (task files), `dsl` (programs), `solve`
(sampling, optimisation), `eval` (metrics, tables); `llm`, `viz`, `cli` on top.
`jaxvl.compile_cache` (imports none of them) turns on JAX's persistent compile cache;
`jaxvl.atomic` (likewise) writes files atomically with the permissions of a plain write.
"""

__version__ = "0.1.0"
