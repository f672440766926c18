"""The session's truth and what runs for it: ExplorerState, its runs, the background jobs and
the presets and stories a scenario can come from. No Panel, no Bokeh models."""
