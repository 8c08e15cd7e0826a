"""A ROS 2 mocap publisher from holofc's 44-byte poses: what vrpn_mocap or mocap4ros2 put
on Zenoh through rmw_zenoh (geometry_msgs/msg/PoseStamped, CDR, rmw_zenoh's keys,
attachment and liveliness tokens), made from the emulator's poses, so that `holofc demo
--mocap ros2` flies on a ROS 2 pose as a lab's vehicle would.

The relay runs on Zenoh's subscriber thread: decode (holofc.protocol.mocap, refusals
counted), encode (holofc.protocol.ros2), put. header.stamp is the pose's capture time,
so the daemon's mocap input sees the sender's sample spacing as with the 44-byte pose.
"""

from __future__ import annotations

import zenoh

from holofc.io.zenoh_session import Ros2Node, keys, ros2_name
from holofc.protocol import mocap, ros2

__all__ = ["MocapRelay"]


class MocapRelay:
    def __init__(self, session: zenoh.Session, vehicle: str, topic: str, domain_id: int = 0,
                 frame_id: str = "world"):
        self.topic = topic
        self.node = Ros2Node(session, f"holofc_mocap_{ros2_name(vehicle)}", domain_id)
        self.pub = self.node.publisher(topic, ros2.POSE_STAMPED)
        self.pose = ros2.PoseBuilder(frame_id)
        self.relayed = 0
        self.invalid = 0        # tracking lost: sent as an all-zero quaternion
        self.refused = 0        # 44-byte poses that did not decode
        self.last_error = ""
        self._sub = session.declare_subscriber(keys(vehicle).mocap_pose, self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            p = mocap.decode(sample.payload.to_bytes())
        except mocap.MocapDecodeError as exc:
            self.refused += 1
            self.last_error = str(exc)
            return
        w, x, y, z = p.q_WB
        q = (x, y, z, w) if p.valid else (0.0, 0.0, 0.0, 0.0)
        if not p.valid:
            self.invalid += 1
        try:
            self.pub.put(self.pose.encode(p.t_ns, p.p_W, q))
            self.relayed += 1
        except (ValueError, zenoh.ZError) as exc:  # a stamp out of range, session closing
            self.refused += 1
            self.last_error = str(exc)

    def counters(self) -> dict:
        return {"topic": self.topic, "relayed": self.relayed, "invalid": self.invalid,
                "refused": self.refused, "last_error": self.last_error}

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass
        self.node.close()
