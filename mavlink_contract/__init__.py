"""What is Kestrel's own on the MAVLink wire, defined once for the bridge and the agent.

Kestrel speaks standard ``common.xml`` MAVLink; its own conventions are the sim reset
(:mod:`.sim_reset`), the lockstep clock (:mod:`.clock`), the camera frame streams and URL
(:mod:`.frames`), PX4's custom-mode numbers (:mod:`.px4_modes`), the ``KS_*`` parameter names
(:mod:`.params`), the signing key file (:mod:`.signing`) and the link URLs every command reads
(:mod:`.urls`). :mod:`.mav_enums` gives MAVLink's own enums typed names, generated from the
dialect definition pymavlink ships (:mod:`.dialect`, read without importing pymavlink, so the
bridge's MAVLink-free simulation may use it). ``sim_bridge`` and ``agent`` both import this
package; it imports neither (nor ``mission``) — an import-linter contract keeps it so. See
docs/mavlink.md, "Kestrel's own".
"""
from .clock import (STEP_END_MESSAGE, STEP_END_MSG_ID, STEP_REQUEST_MESSAGE, STEP_REQUEST_MSG_ID,
                    ClockMode)
from .frames import (CHUNK_BYTES, DEPTH_SCALE_M, FRAME_URL_PREFIX, FrameEncoding, FrameStream,
                     FrameUrl, build_frame_url, frame_packets, parse_frame_url)
from .mav_enums import (AutopilotType, CommandResult, LandedState, ParamType, Severity,
                        SystemStatus)
from .params import (KS_CAM_MAX_M, KS_CAM_RATE, KS_COLL_RADIUS, KS_MISSION_MAX, KS_OBL_LAND_T,
                     KS_PARAMS, KS_STEP_S, KestrelParam)
from .px4_modes import (PX4AutoSubMode, PX4MainMode, PX4PosctlSubMode, pack_custom_mode,
                        unpack_custom_mode)
from .signing import SIGNING_EPOCH_S, SigningKeyError, load_signing_key
from .sim_reset import (ACK_SEED_FIELD, DEFAULT_START_STATE, MAX_SEED, SIM_RESET_COMMAND,
                        SimResetParamError, SimResetRequest, StartState, decode_sim_reset,
                        encode_sim_reset)
from .urls import LinkUrl, LinkUrlError, Scheme, parse_link_url

__all__ = [
    "ACK_SEED_FIELD", "AutopilotType", "CHUNK_BYTES", "ClockMode", "CommandResult",
    "DEFAULT_START_STATE", "DEPTH_SCALE_M", "FRAME_URL_PREFIX", "FrameEncoding", "FrameStream",
    "FrameUrl", "KS_CAM_MAX_M", "KS_CAM_RATE", "KS_COLL_RADIUS", "KS_MISSION_MAX", "KS_OBL_LAND_T",
    "KS_PARAMS", "KS_STEP_S", "KestrelParam", "LandedState", "LinkUrl", "LinkUrlError", "MAX_SEED",
    "PX4AutoSubMode", "PX4MainMode", "PX4PosctlSubMode", "ParamType", "SIGNING_EPOCH_S",
    "SIM_RESET_COMMAND", "STEP_END_MESSAGE", "STEP_END_MSG_ID", "STEP_REQUEST_MESSAGE",
    "STEP_REQUEST_MSG_ID", "Scheme", "Severity", "SigningKeyError", "SimResetParamError",
    "SimResetRequest", "StartState", "SystemStatus", "build_frame_url", "decode_sim_reset",
    "encode_sim_reset", "frame_packets", "load_signing_key", "pack_custom_mode", "parse_frame_url",
    "parse_link_url", "unpack_custom_mode"
]
