"""Run folders and multi-seed runs: one seed's folder (:mod:`.folder`), several seeds ranked (:mod:`.sweep`)."""

from sb3_hlsl.runs.folder import RunFolderError, RunSpec
from sb3_hlsl.runs.leaderboard import Leaderboard, SeedRecord
from sb3_hlsl.runs.sweep import SweepError, train_seeds

__all__ = ["Leaderboard", "RunFolderError", "RunSpec", "SeedRecord", "SweepError", "train_seeds"]
