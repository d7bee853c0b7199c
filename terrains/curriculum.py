"""Terrain curriculum (legged_gym rule) on torch, device-agnostic, no host sync in ``update``."""

from __future__ import annotations

import warnings

import torch

from .config import TERRAIN_TYPES
from .terrain import Terrain


class TerrainCurriculum:
    """Assigns every env to a tile ``(level, col)`` and moves it between levels after each episode.

    Columns: env ``e`` gets column ``floor(e * num_cols / num_envs)``, so the envs per type follow the column
    share per type. Initial levels: uniform in ``[0, max_init_level]``.

    Rule (``update``): an env moves up one level when it walked farther than ``tile_size / 2``; down one when
    it covered less than half the commanded distance (and did not move up); levels stay >= 0; an env that
    moves up from the top level goes to a uniformly random level.

    Args:
        terrain: the generated terrain.
        num_envs: number of envs.
        device: torch device (``"cpu"``, ``"cuda:0"``, ...).
        seed: seed of the curriculum's torch generator.
        max_init_level: highest initial level (default ``num_rows - 1``, clipped to it).
    """

    def __init__(
        self,
        terrain: Terrain,
        num_envs: int,
        device: str | torch.device = "cpu",
        seed: int = 0,
        max_init_level: int | None = None,
    ):
        if not isinstance(num_envs, int) or num_envs <= 0:
            raise ValueError(f"num_envs must be an int > 0, got {num_envs!r}")
        self.device = torch.device(device)
        self.num_envs = num_envs
        self.num_rows, self.num_cols = terrain.num_rows, terrain.num_cols
        self.tile_size = float(terrain.tile_size)
        if max_init_level is None:
            max_init_level = self.num_rows - 1
        if max_init_level < 0:
            raise ValueError(f"max_init_level must be >= 0, got {max_init_level}")
        self.max_init_level = min(int(max_init_level), self.num_rows - 1)
        self.type_names = list(terrain.tile_type_names)  # per column (not per TERRAIN_TYPES index)
        self.tile_origins = torch.as_tensor(terrain.tile_origins, dtype=torch.float32, device=self.device)
        self.col_type_ids = torch.as_tensor(terrain.tile_type_ids, dtype=torch.long, device=self.device)
        self.aim_points = torch.as_tensor(terrain.aim_points(), dtype=torch.float32, device=self.device)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(int(seed))
        self.cols = torch.div(
            torch.arange(num_envs, device=self.device) * self.num_cols, num_envs, rounding_mode="floor"
        )
        self.levels = torch.randint(
            0, self.max_init_level + 1, (num_envs,), device=self.device, generator=self.generator
        )

    @property
    def env_type_ids(self) -> torch.Tensor:
        """``(num_envs,) long`` index into ``TERRAIN_TYPES`` of each env's tile."""
        return self.col_type_ids[self.cols]

    def env_type_name(self, env: int) -> str:
        """The terrain type of env ``env``'s tile (reads one index from the device: for logs and analysis)."""
        return TERRAIN_TYPES[int(self.env_type_ids[env])]

    def spawn_positions(self, env_ids: torch.Tensor | None = None) -> torch.Tensor:
        """World spawn points ``(len(env_ids), 3)`` (tile centre on the surface) of the envs' current tiles."""
        if env_ids is None:
            return self.tile_origins[self.levels, self.cols]
        return self.tile_origins[self.levels[env_ids], self.cols[env_ids]]

    def spawn_aims(self) -> torch.Tensor:
        """World ``(x, y)`` ``(num_envs, 2)`` of the tall obstacle nearest each env's spawn point on its current tile
        (``Terrain.aim_points``; NaN where the tile has none)."""
        return self.aim_points[self.levels, self.cols]

    def update(self, env_ids: torch.Tensor, distance: torch.Tensor, commanded_distance: torch.Tensor) -> None:
        """Apply the rule to ``env_ids`` after their episode.

        Args:
            env_ids: ``(K,) long`` envs whose episode ended.
            distance: ``(K,)`` distance (m) walked from the spawn point in the episode.
            commanded_distance: ``(K,)`` distance (m) the commands asked for (|v_cmd| x episode time).
        """
        env_ids = env_ids.to(self.device, torch.long)
        self.levels[env_ids] = self._next_levels(self.levels[env_ids], distance, commanded_distance)

    def update_masked(self, mask: torch.Tensor, distance: torch.Tensor, commanded_distance: torch.Tensor) -> None:
        """Same rule for the envs where ``mask`` is True (no index extraction, hence no host sync).

        Args:
            mask: ``(num_envs,) bool`` envs whose episode ended.
            distance, commanded_distance: ``(num_envs,)`` as in ``update`` (ignored where ``mask`` is False).
        """
        mask = mask.to(self.device, torch.bool)
        torch.where(mask, self._next_levels(self.levels, distance, commanded_distance), self.levels, out=self.levels)

    def _next_levels(self, levels: torch.Tensor, distance: torch.Tensor, commanded: torch.Tensor) -> torch.Tensor:
        distance = distance.to(self.device, torch.float32)
        commanded = commanded.to(self.device, torch.float32)
        move_up = distance > self.tile_size / 2.0
        move_down = (distance < 0.5 * commanded) & ~move_up
        levels = levels + move_up.long() - move_down.long()
        rand = torch.randint(0, self.num_rows, levels.shape, device=self.device, generator=self.generator)
        return torch.where(levels >= self.num_rows, rand, levels.clamp(min=0))

    def mean_level_per_type(self) -> dict[str, torch.Tensor]:
        """Mean level (0-d float tensors on the device) of the envs on each terrain type present."""
        type_ids = self.env_type_ids
        k = len(TERRAIN_TYPES)
        sums = torch.zeros(k, device=self.device).index_add_(0, type_ids, self.levels.float())
        ones = torch.ones(type_ids.shape[0], device=self.device)
        counts = torch.zeros(k, device=self.device).index_add_(0, type_ids, ones)
        means = sums / counts.clamp(min=1.0)  # a few kernels per step instead of seven per type
        return {t: means[TERRAIN_TYPES.index(t)] for t in dict.fromkeys(self.type_names)}

    def _levels_like(self, saved_levels: torch.Tensor, saved_cols: torch.Tensor) -> torch.Tensor:
        """Levels ``(num_envs,)`` for this curriculum's columns, drawn from ``saved_levels`` of the same column."""
        out = torch.empty(self.num_envs, dtype=torch.long, device=self.device)
        for c in range(self.num_cols):
            mine = self.cols == c
            pool = saved_levels[saved_cols == c]
            if pool.numel() == 0:
                pool = saved_levels
            pick = torch.randint(0, pool.numel(), (int(mine.sum()),), device=self.device, generator=self.generator)
            out[mine] = pool[pick]
        return out

    def state_dict(self) -> dict:
        """Resumable state: levels, cols and the generator state (CPU tensors)."""
        return dict(
            levels=self.levels.cpu().clone(),
            cols=self.cols.cpu().clone(),
            generator_state=self.generator.get_state().clone(),
            num_rows=self.num_rows,
            num_cols=self.num_cols,
        )

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`. A state of another number of envs (e.g. a 4096-env checkpoint resumed with
        1024) keeps this curriculum's column assignment and draws each env's level from the saved levels of its
        column (of all saved envs if the column had none), with a warning."""
        for key in ("levels", "cols"):
            if key not in state:
                raise KeyError(f"TerrainCurriculum state_dict is missing {key!r}")
            if state[key].dim() != 1:
                raise ValueError(f"state[{key!r}] must be 1-D (one entry per env), got shape {tuple(state[key].shape)}")
        if state["levels"].shape != state["cols"].shape:
            raise ValueError(
                f"state['levels'] {tuple(state['levels'].shape)} and state['cols'] "
                f"{tuple(state['cols'].shape)} disagree"
            )
        grid = (state.get("num_rows", self.num_rows), state.get("num_cols", self.num_cols))
        if grid != (self.num_rows, self.num_cols):
            raise ValueError(
                f"state is for a {state.get('num_rows')} x {state.get('num_cols')} terrain, "
                f"this one is {self.num_rows} x {self.num_cols}"
            )
        levels = state["levels"].to(self.device, torch.long)
        cols = state["cols"].to(self.device, torch.long)
        if bool((levels < 0).any()) or bool((levels >= self.num_rows).any()):
            raise ValueError("state['levels'] out of range [0, num_rows)")
        if bool((cols < 0).any()) or bool((cols >= self.num_cols).any()):
            raise ValueError("state['cols'] out of range [0, num_cols)")
        if levels.shape[0] != self.num_envs:
            warnings.warn(
                f"TerrainCurriculum: state of {levels.shape[0]} envs loaded into {self.num_envs}; levels "
                "are drawn per terrain column from the saved levels",
                stacklevel=2,
            )
            levels, cols = self._levels_like(levels, cols), self.cols.clone()
        self.levels.copy_(levels)
        self.cols.copy_(cols)
        if "generator_state" in state:
            saved = state["generator_state"].to("cpu", torch.uint8)  # torch.load(map_location="cuda") moves it
            if saved.numel() == self.generator.get_state().numel():
                self.generator.set_state(saved)
            else:  # a CUDA (Philox) state into a CPU generator or the reverse: streams do not transfer
                warnings.warn(
                    "TerrainCurriculum: the saved generator state is of another device type; the level "
                    "draws continue from this curriculum's own seed",
                    stacklevel=2,
                )
