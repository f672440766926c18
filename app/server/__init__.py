"""Serving: the operator's limits and admission, links, the event-loop lag monitor and where
the assets are read from."""
