"""PDM-Closed's parts (Dauner et al. 2023, tuplan_garage): path, centreline search, forecasts,
IDM proposals, batched LQR simulation, scorer. The planner is ``mbappe.planners.pdm_closed``;
docs/pdm_closed.md maps each part to the public code and says where SUMO differs."""
