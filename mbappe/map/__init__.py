from mbappe.map.roadmap import Connection, Lane, LaneProjection, RoadMap

__all__ = ["Connection", "Lane", "LaneProjection", "RoadMap"]
