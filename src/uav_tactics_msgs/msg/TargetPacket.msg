# A target report on the shared channel /target_packets, sent by the decision node of the UAV that sensed the
# target and relayed by the others within their communication radius. Only decision nodes read it.

# stamp: when the target was sensed (the sender's ROS clock); frame_id: world (ENU, metres).
std_msgs/Header header

# The UAV that sensed the target (1-based).
uint16 sender_id

# The sender's process start, system time [ns] (never the ROS clock, which reads 0 before the first /clock).
# Replay state is keyed on (sender_id, boot_id, seq): a restarted sender has a new boot_id.
uint64 boot_id

# Per (sender_id, boot_id), strictly increasing.
uint32 seq

# The UAV that sent this copy (== sender_id on the first hop).
uint16 relay_id

# 0 on the sender's own copy; +1 per relay. Copies beyond the hop limit (default 3) are not relayed.
uint8 hops

# Target id (1-based).
uint16 target_id

# Target position when sensed [m, world].
geometry_msgs/Point position

# Target velocity estimate [m/s, world].
geometry_msgs/Vector3 velocity

# Position of relay_id when it sent this copy [m, world]; the receiver accepts the copy only when this is within
# its communication radius (horizontal distance).
geometry_msgs/Point relay_position

# Threat level epsilon of the target, in [0, 1] (from the scenario's target table).
float64 threat

# Importance eta of the target, in [0, 1] (from the scenario's target table).
float64 importance

# Authentication (issue 7; docs/security.md): HMAC-SHA256 tags with the keys of the lab's key file. A packet whose
# key_id and tag are empty is unsigned (rejected by a node that requires authentication).
# Id of the key that produced `tag`: 'uav<sender_id>' (empty: unsigned).
string<=16 key_id

# HMAC-SHA256 [32 bytes] by the sender's key over the sensed fields: sender_id, boot_id, seq, target_id,
# header.stamp, position, velocity, threat, importance and header.frame_id. Copied unchanged by every relay.
uint8[<=32] tag

# HMAC-SHA256 [32 bytes] by relay_id's key over relay_id, hops, relay_position and `tag`: set by the sender on its
# own copy (hops 0) and replaced by every relay, so a forged copy cannot move relay_position or lower hops.
uint8[<=32] relay_tag
