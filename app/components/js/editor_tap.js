
if (pd.active && nodes.selected.indices.length) { nodes.selected.indices = []; }
