"""What a run leaves for people to look at: Rerun recordings and their blueprint
(`rerun_log`, `rerun_layout`, `rerun_shot`), their bit-exact replay (`replay`), the
matplotlib figures (`figures`) and the files GIS tools open (`gis`). It may import the
core, never the processes or the CLI.
"""
