"""``skyweave campaign SPEC.toml``: fault / parameter campaigns of lockstep missions (issue 16 items 3-4).

Pure cores: :mod:`.spec` (spec parsing and validation -> points), :mod:`.patch` (dotted paths
into a scenario TOML), :mod:`.rows` (point -> mission arguments, summary -> table row,
resume), :mod:`.stats` (Wilson intervals, mean CI, per-point aggregates). Shells:
:mod:`.execute` (local pool / Ray), :mod:`.tables` (Parquet, plots, docs), :mod:`.cli`.
"""
