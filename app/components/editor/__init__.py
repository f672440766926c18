"""The network editor: the component, its Bokeh drawing, its overlays and its pure parts."""
