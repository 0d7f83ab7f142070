"""The bridge's visualisation: the road and the traffic of a :class:`~arl_sim_bridge.world.World`
as ``visualization_msgs/MarkerArray`` (``/arl/viz/road``, ``/arl/viz/markers``), in ``map``."""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

from arl_planner.ros import ros_io
from arl_planner.ros.ros_io import pose_message
from arl_sim_bridge.world import World, to_rep103


def _marker(ns: str, ident: int, kind: int, stamp_ns: int, rgba: tuple[float, ...]) -> Marker:
    marker = Marker(header=ros_io.header(stamp_ns), ns=ns, id=ident, type=kind, action=Marker.ADD)
    marker.pose.orientation.w = 1.0
    marker.color.r, marker.color.g, marker.color.b, marker.color.a = rgba
    return marker


def _clear_all(stamp_ns: int) -> Marker:
    # First in every array: viewers drop what the topic drew before (old roads, gone cars).
    return Marker(header=ros_io.header(stamp_ns), action=Marker.DELETEALL)


def road_markers(world: World, stamp_ns: int, *, spacing: float = 2.0) -> MarkerArray:
    """Lane centre lines and road edges of a :class:`~arl_sim_bridge.world.World`.

    Args:
        world: The world to draw.
        stamp_ns: Stamp of every marker.
        spacing: Sampling distance along lanes [m].
    """
    markers = [_clear_all(stamp_ns)]
    lanes = world.road.lanes
    for lane_id in range(len(lanes.length)):
        s = np.append(np.arange(0.0, lanes.length[lane_id], spacing), lanes.length[lane_id])
        ids = np.full(len(s), lane_id)
        for ns, lat, rgba, width in (
                ("lanes", 0.0, (0.6, 0.6, 0.6, 0.6), 0.1),
                ("road_edges_left", -lanes.width[lane_id] / 2, (1.0, 1.0, 1.0, 1.0), 0.15),
                ("road_edges_right", lanes.width[lane_id] / 2, (1.0, 1.0, 1.0, 1.0), 0.15)):
            xy, _ = to_rep103(*lanes.pose(ids, s, lat))
            marker = _marker(ns, lane_id, Marker.LINE_STRIP, stamp_ns, rgba)
            marker.scale.x = width
            marker.points = [Point(x=x, y=y, z=0.0) for x, y in xy.tolist()]
            markers.append(marker)
    return MarkerArray(markers=markers)


def traffic_markers(world: World, stamp_ns: int) -> MarkerArray:
    """Vehicles and objects of a :class:`~arl_sim_bridge.world.World`, as boxes."""
    markers = [_clear_all(stamp_ns)]
    centers, headings, lengths, widths = world.boxes()
    n_vehicles = len(world.others()[0])
    for i, ((x, y), yaw, length, width) in enumerate(zip(centers.tolist(), headings.tolist(),
                                                         lengths.tolist(), widths.tolist(),
                                                         strict=True)):
        vehicle = i < n_vehicles
        marker = _marker("vehicles" if vehicle else "objects", i, Marker.CUBE, stamp_ns,
                         (0.2, 0.4, 1.0, 1.0) if vehicle else (1.0, 0.5, 0.0, 1.0))
        marker.pose = pose_message(x, y, yaw)
        marker.scale.x, marker.scale.y, marker.scale.z = length, width, 1.5
        markers.append(marker)
    return MarkerArray(markers=markers)
