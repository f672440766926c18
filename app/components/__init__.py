"""The page: one ``pn.viewable.Viewer`` per part, each drawing what it reads from the state and
writing the fields it edits (``editor/`` holds the network editor)."""
