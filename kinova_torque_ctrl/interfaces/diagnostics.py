"""/inner_loop/diagnostics' layout without ROS: the codes, the order of its values and the
function that lays a tick out so (`interfaces.messages` re-exports them with the message;
the Kortex cyclic process, which loads no ROS type, fills its state records with it)."""

from __future__ import annotations

import numpy as np

COMPENSATOR_CODES = {"ID": 0.0, "PF": 1.0, "ET": 2.0, "HY": 3.0}
#: /inner_loop/diagnostics' data, in this order (the label of its one layout dimension):
#: data[0], data[1] = sec, nanosec of the stamp of the joint state the tick answered (exact
#: integers in float64: Float64MultiArray has no header), then the tick's power logging.
DIAGNOSTICS_LAYOUT = (
    "stamp_sec,stamp_nanosec,"
    "compensator(0=ID,1=PF,2=ET,3=HY),V[J],sKs[W],s_u_fb[W],fallback,blend,saturated,"
    "s[7],u_fb[7],u_r[7],qp_ok,qdd_c_age[s]"
)
DIAGNOSTICS_SIZE = 32


def diagnostics_data(out, stamp_ns: int, qp_ok: bool = True) -> np.ndarray:
    """The inner loop's power logging (an InnerLoopOutput) in DIAGNOSTICS_LAYOUT order, for
    the tick that answered the joint state stamped `stamp_ns`."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)  # as ns_to_time, without a message
    return np.concatenate([
        [float(sec), float(nanosec), COMPENSATOR_CODES[out.compensator], out.V, out.s_K_s,
         out.s_u_fb, float(out.fallback), out.blend, float(out.saturated)],
        out.s, out.u_fb, out.u_r, [float(qp_ok), out.qdd_c_age],
    ])
