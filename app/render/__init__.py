"""Pure functions from results to ColumnDataSource data, figures and text; tested without a
server. Nothing here imports the state, the components or Panel's page machinery."""
