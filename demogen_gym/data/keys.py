"""Every key that names data in observations, infos, options and files.

One module owns them so that a reader and a writer can never disagree on a name (the
official DemoGen code reads ``state`` and writes ``agent_pos`` for the same array).
"""

from __future__ import annotations

# --- observation keys -------------------------------------------------------------
POINT_CLOUD = "point_cloud"
"""``(N, 3)`` xyz or ``(N, 6)`` xyz+rgb (rgb in [0, 1]), world frame, metres."""
AGENT_POS = "agent_pos"
"""``(8,)`` EE position (3), EE quaternion w,x,y,z (4), gripper opening in [0, 1] (1)."""
POINT_LABELS = "point_labels"
"""``(N,)`` int: 0 robot/other, k for ``object_names[k - 1]``."""
POINT_MASK = "point_mask"
"""``(M,)`` bool: which rows of an un-sampled cloud are valid points."""
DEPTH = "depth"
"""``(H, W)`` float32 metric depth along the camera axis."""
RGB = "rgb"
"""``(H, W, 3)`` uint8 colour image."""
SEGMENTATION = "segmentation"
"""``(H, W)`` int32 per-pixel object label (same code as ``point_labels``)."""

# --- env ids that other modules must recognise -------------------------------------
REAL_ROBOT_ENV_ID = "DemoGen/RealRobot-v0"
SYNTHETIC_ENV_ID = "DemoGen/Synthetic-v0"

# --- info keys ----------------------------------------------------------------------
IS_SUCCESS = "is_success"
OBJECT_POSES = "object_poses"
ACTION_CLIPPED = "action_clipped"
EE_TARGET = "ee_target"
INFO_IK_ERROR = "ik_error"
"""IK-controlled backends: position error (m) of the IK solution for the step's target."""
INFO_IK_ORIENTATION_ERROR = "ik_orientation_error"
"""IK-controlled backends: orientation error (rad) of the IK solution."""
INFO_IK_REACHED = "ik_reached"
"""IK-controlled backends: whether the IK met its tolerance (False: target unreachable)."""
INFO_DRIVER_ERROR = "driver_error"
INFO_STALE_FRAMES = "stale_frames"
"""Real-robot step info: reads in a row that returned no newer camera frame (the step saw the one before)."""
"""RealRobotEnv, only when a driver error ended the episode: its message."""
INFO_EPISODE = "episode"
"""SyntheticDemoEnv: index of the episode being replayed."""
INFO_EXPERT_ACTION = "expert_action"
"""SyntheticDemoEnv: the recorded action at the current step (what a policy should output next)."""
INFO_STEP_EXPERT_ACTION = "step_expert_action"
"""SyntheticDemoEnv (step only): the recorded action the step's reward was computed against."""

# --- privileged state keys (``privileged_state()``: what a scripted expert may read) ---
# OBJECT_POSES (above) is shared with the info dict.
STATE_EE_POSE = "ee_pose"
"""``(7,)`` EE pose (x, y, z, qw, qx, qy, qz), world frame."""
STATE_GRIPPER_OPENING = "gripper_opening"
"""Gripper opening in ``[0, 1]`` (1 = open)."""
STATE_HANDLE_POS = "handle_pos"
"""DrawerClose: ``(3,)`` centre of the drawer's handle bar."""
STATE_DRAWER_OPENING = "drawer_opening"
"""DrawerClose: how far the drawer is open (m)."""
STATE_HANDLE_PIVOT = "handle_pivot"
"""FaucetOpen: ``(3,)`` the faucet handle's pivot."""
STATE_HANDLE_ANGLE = "handle_angle"
"""FaucetOpen: the handle's angle (rad, 0 = closed)."""
STATE_GRIP_TOP = "grip_top"
"""HandlePress: ``(3,)`` top of the lever's grip."""
STATE_HANDLE_PRESSED = "handle_pressed"
"""HandlePress: how far the lever is pressed (m)."""
STATE_RING_HANDLE = "ring_handle"
"""Assembly: ``(3,)`` the ring's handle."""
STATE_PEG_TOP = "peg_top"
"""Assembly: ``(3,)`` MetaWorld's success target on top of the peg."""
STATE_LEFT_EE_POSE = "left_ee_pose"
"""Bimanual: ``(7,)`` the left arm's EE pose (``ee_pose`` is the same array)."""
STATE_RIGHT_EE_POSE = "right_ee_pose"
"""Bimanual: ``(7,)`` the right arm's EE pose."""
STATE_LEFT_GRIPPER_OPENING = "left_gripper_opening"
"""Bimanual: the left gripper's opening in ``[0, 1]`` (``gripper_opening`` is the same value)."""
STATE_RIGHT_GRIPPER_OPENING = "right_gripper_opening"
"""Bimanual: the right gripper's opening in ``[0, 1]``."""

# --- reset option keys --------------------------------------------------------------
OPT_OBJECT_POSES = "object_poses"
OPT_MASKS = "masks"
"""RealRobotEnv: ``{name: (H, W) bool}`` first-frame masks, one per object."""
OPT_BOXES = "boxes"
"""RealRobotEnv: ``{name: (low, high)}`` world-frame boxes, one per object."""
OPT_PROMPTS = "prompts"
"""Real-env reset option: ``{name: xyz}``, one world point on each object (automatic first-frame labels)."""
OPT_EPISODE = "episode"
"""SyntheticDemoEnv: index of the episode to replay."""
OPT_CHECK_RANGE = "check_range"
"""Sim envs: ``False`` checks requested object poses only for being physical (resting height,
upright, yaw within the object's ``yaw_limit``, no overlap), not against the workspace's x/y/yaw
ranges (out-of-distribution evaluation)."""

# --- obstacles (out-of-distribution extension) --------------------------------------
INFO_OBSTACLE_CONTACTS = "obstacle_contacts"
"""Step info of a sim env made with ``obstacles=``: contacts between the robot or a held
object and an obstacle in this step (0 without obstacles)."""

# --- zarr dataset layout (diffusion_policy / DP3 ReplayBuffer compatible) -----------
DATA_GROUP = "data"
META_GROUP = "meta"
DATA_POINT_CLOUD = f"{DATA_GROUP}/{POINT_CLOUD}"
DATA_AGENT_POS = f"{DATA_GROUP}/{AGENT_POS}"
DATA_ACTION = f"{DATA_GROUP}/action"
META_EPISODE_ENDS = f"{META_GROUP}/episode_ends"
META_INITIAL_OBJECT_POSES = f"{META_GROUP}/initial_object_poses"
"""``(E, K, 7)``: per episode, per object, pose at reset."""
META_FIRST_FRAME_LABELS = f"{META_GROUP}/first_frame_point_labels"
"""``(E, N)``: per episode, the labels of the first observation's points."""
META_CAMERA_INTRINSICS = f"{META_GROUP}/camera_intrinsics"
"""``(3, 3)`` pinhole matrix K."""
META_CAMERA_EXTRINSICS = f"{META_GROUP}/camera_extrinsics"
"""``(4, 4)`` camera-to-world transform (OpenCV camera axes: x right, y down, z forward)."""
META_EPISODE_SEEDS = f"{META_GROUP}/episode_seeds"

# --- zarr attributes (stored on the root group) -------------------------------------
ATTR_ENV_ID = "env_id"
ATTR_ENV_KWARGS = "env_kwargs"
ATTR_OBJECT_NAMES = "object_names"
ATTR_FORMAT_VERSION = "demogen_format_version"
ATTR_EPISODES_TRIED = "episodes_tried"
ATTR_CAMERA_RESOLUTION = "camera_resolution"
ATTR_WORKSPACES = "workspaces"
"""``{"evaluation": [...], "generation": [...]}``: each a list of ObjectRange fields."""
ATTR_PARSE_DISTANCE = "parse_distance"
"""The task's EE-to-object distance (m) under which the demo is in a skill segment."""
ATTR_PARSE_METRIC = "parse_metric"
"""``"centre"`` or ``"nearest"``: what the parse distance is measured to."""
PARSE_METRICS = ("centre", "nearest")
"""The values of :data:`ATTR_PARSE_METRIC`: distances to the object's first-frame centre, or to its nearest point."""
ATTR_GENERATION = "generation"
"""How a generated dataset was made (arguments, source path), for resuming safely."""
ATTR_COLLECTION = "collection"
"""How a collected dataset was made (env, seed, counts), for resuming safely."""
ATTR_COMMITTED_EPISODES = "committed_episodes"
"""Episodes committed: written last, atomically, by every commit; what lies past it is unfinished."""
ATTR_ACTION_LAYOUT = "action_layout"
"""The parts of ``data/action`` (:meth:`demogen_gym.data.layout.Layout.to_dict`); absent: ``SINGLE_ARM``."""
ATTR_AGENT_POS_LAYOUT = "agent_pos_layout"
"""The parts of ``data/agent_pos`` (:meth:`demogen_gym.data.layout.Layout.to_dict`); absent: ``SINGLE_ARM``."""

# --- generated datasets ------------------------------------------------------------
META_TARGET_OBJECT_POSES = f"{META_GROUP}/target_object_poses"
"""``(E, K, 7)``: the object configuration each generated episode was made for."""
META_SOURCE_INDEX = f"{META_GROUP}/source_index"
"""``(E,)``: which source episode each generated episode was adapted from."""
DATA_OBJECT_STAGES = f"{DATA_GROUP}/object_stages"
"""``(T, K)`` int8: per frame and object, 0 to-do, 1 doing, 2 done."""
ATTR_OBSTACLES = "obstacles"
"""Generated datasets: the obstacle shapes (JSON list) the demos were planned around."""
META_DISTURBANCES = f"{META_GROUP}/disturbances"
"""ADR datasets: one row per disturbance, ``[episode, frame, object index, x, y, z, qw, qx, qy, qz]``
(the object's new pose from observation ``frame`` on), float64. Stored per episode like every
``meta/`` array, ``(E, n, 10)`` with ``n`` the run's ``[adr] disturbances``;
:func:`demogen_gym.generation.adr.disturbance_rows` gives the ``(D, 10)`` rows."""
FORMAT_VERSION = 1

# --- imported datasets ---------------------------------------------------------------
ATTR_MANUAL_SEGMENTS = "manual_segments"
"""Per object, in object order, its skill's ``[start, end)`` source frames, given by hand
(the DemoGen release's parsing frames); the generation config's ``manual_segments``."""
ATTR_IMPORTED_FROM = "imported_from"
"""How an imported dataset was converted (source path, masks, parsing frames, action mode)."""

# --- chunk digests (demogen_gym.data.digests) -----------------------------------------
DIGESTS_FILE = "chunk_digests.json"
"""The manifest of a dataset's committed chunks, a JSON document beside the arrays (not a zarr key)."""
ATTR_CHUNK_DIGESTS = "chunk_digests"
"""Attribute of the ``meta`` group (not the root): the name of the manifest the dataset was written
with, so that a deleted manifest is an error rather than a dataset of the earlier layout."""
DIGESTS_FORMAT = "format"
DIGESTS_FORMAT_NAME = "demogen-chunk-digests"
DIGESTS_VERSION = "version"
DIGESTS_HASH = "hash"
DIGESTS_COMMITTED = ATTR_COMMITTED_EPISODES
"""The committed episode count the manifest was written for (the commit it is part of)."""
DIGESTS_ARRAYS = "arrays"
"""Per array key (``data/point_cloud``): its :data:`DIGESTS_ROWS`, :data:`DIGESTS_CHUNKS` and :data:`DIGESTS_TAIL`."""
DIGESTS_ROWS = "rows"
"""The rows of the array the entry covers (its committed rows)."""
DIGESTS_CHUNKS = "chunks"
"""Chunk key (``3.0.0``, zarr's name of the chunk at that position) to the hex digest of its stored bytes."""
DIGESTS_TAIL = "tail"
"""Hex digest of the decoded committed rows of the last chunk when it is partial (else absent)."""
