"""Foreign versions of an aptlab run, written with the MCAP ecosystem's official writers.

What a facility's DAQ writes instead of the log format: a ROS 2 system (CDR messages of
the standard packages under its own topic names) and a vendor's protobuf with its own
field names and kN, degrees and rpm. Each comes with the channel map that reads it back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aptlab.runlog import SETPOINT, SHAFT_STATE, SIDES, RunLog, hub_topic, suspension_topic, tie_rod_topic

ROS_SIDE = {"left": "L", "right": "R"}

_HEADER = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
_VECTOR3 = """================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
"""
MSGDEFS = {
    "geometry_msgs/msg/WrenchStamped": "std_msgs/Header header\ngeometry_msgs/Wrench wrench\n" + _HEADER
    + "================================================================================\n"
      "MSG: geometry_msgs/Wrench\ngeometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n" + _VECTOR3,
    "geometry_msgs/msg/AccelStamped": "std_msgs/Header header\ngeometry_msgs/Accel accel\n" + _HEADER
    + "================================================================================\n"
      "MSG: geometry_msgs/Accel\ngeometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n" + _VECTOR3,
    "geometry_msgs/msg/Vector3Stamped": "std_msgs/Header header\ngeometry_msgs/Vector3 vector\n"
    + _HEADER + _VECTOR3,
    "sensor_msgs/msg/JointState": "std_msgs/Header header\nstring[] name\nfloat64[] position\n"
    "float64[] velocity\nfloat64[] effort\n" + _HEADER,
    "std_msgs/msg/Float64MultiArray": "std_msgs/MultiArrayLayout layout\nfloat64[] data\n"
    "================================================================================\n"
    "MSG: std_msgs/MultiArrayLayout\nstd_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n"
    "================================================================================\n"
    "MSG: std_msgs/MultiArrayDimension\nstring label\nuint32 size\nuint32 stride\n",
}

ROS2_MAP = """\
# A ROS 2 DAQ: geometry_msgs and sensor_msgs under the facility's own topic names
format_version = 1
name = "ros2-daq"

[sides]
L = "left"
R = "right"

[[channel]]
topic = "/daq/trolley{i}/wheel_{side}/wrench"
to = "/trolley/{i}/hub/{side}"
time = "header.stamp"
fields = { fx_N = "wrench.force.x", fy_N = "wrench.force.y", fz_N = "wrench.force.z", mx_Nm = "wrench.torque.x", my_Nm = "wrench.torque.y", mz_Nm = "wrench.torque.z" }

[[channel]]
topic = "/daq/trolley{i}/wheel_{side}/accel"
to = "/trolley/{i}/hub/{side}"
time = "header.stamp"
fields = { az_mps2 = "accel.linear.z" }

[[channel]]
topic = "/daq/shaft/joint_states"
to = "/shaft/state"
time = "header.stamp"
fields = { angle_rad = "position[0]", speed_radps = "velocity[0]", torque_Nm = "effort[0]" }

[[channel]]
topic = "/daq/shaft/bearing_moment"
to = "/shaft/state"
time = "header.stamp"
fields = { mx_Nm = "vector.x", my_Nm = "vector.y" }

[[channel]]
topic = "/daq/control/setpoint"
to = "/control/setpoint"
fields = { speed_mps = "data[0]", sideslip_rad = "data[1]", load_N = "data[2]" }

[[channel]]
topic = "/daq/trolley{i}/tie_rod"
to = "/trolley/{i}/tie_rod"
[channel.fields]
displacement_m = { path = "data[0]", unit = "mm" }
force_N = "data[1]"
"""


def _stamp(t: int) -> dict:
    return {"sec": int(t // 1_000_000_000), "nanosec": int(t % 1_000_000_000)}


def _strokes_map(trolleys: list[int]) -> str:
    out = []
    for k, (i, s) in enumerate((i, s) for i in trolleys for s in SIDES):
        out.append(f'\n[[channel]]\ntopic = "/daq/suspension"\nto = "{suspension_topic(i, s)}"\n'
                   f'fields = {{ stroke_m = {{ path = "data[{k}]", unit = "mm" }} }}\n')
    return "".join(out)


def write_ros2(log: RunLog, path: str | Path) -> str:
    """``log``'s DAQ topics as a ROS 2 (CDR) MCAP file; returns the channel map that reads it."""
    from mcap_ros2.writer import Writer

    n = max(int(name.split("/")[2]) for name in log.topics if name.startswith("/trolley/"))
    with open(path, "wb") as f:
        w = Writer(f)
        schemas = {name: w.register_msgdef(name, text) for name, text in MSGDEFS.items()}
        wrench, accel = schemas["geometry_msgs/msg/WrenchStamped"], schemas["geometry_msgs/msg/AccelStamped"]
        vec, joint = schemas["geometry_msgs/msg/Vector3Stamped"], schemas["sensor_msgs/msg/JointState"]
        array = schemas["std_msgs/msg/Float64MultiArray"]
        layout = {"dim": [], "data_offset": 0}
        sp = log.topic(SETPOINT)
        for k, t in enumerate(sp.t_ns.tolist()):
            w.write_message("/daq/control/setpoint", array, {"layout": layout, "data": [
                float(sp.fields[f][k]) for f in ("speed_mps", "sideslip_rad", "load_N")]}, log_time=t, publish_time=t)
        sh = log.topic(SHAFT_STATE)
        cols = {f: sh.fields[f].tolist() for f in sh.fields}
        for k, t in enumerate(sh.t_ns.tolist()):
            header = {"stamp": _stamp(t), "frame_id": "shaft"}
            w.write_message("/daq/shaft/joint_states", joint, {
                "header": header, "name": ["shaft"], "position": [cols["angle_rad"][k]],
                "velocity": [cols["speed_radps"][k]], "effort": [cols["torque_Nm"][k]]}, log_time=t, publish_time=t)
            w.write_message("/daq/shaft/bearing_moment", vec, {"header": header, "vector": {
                "x": cols["mx_Nm"][k], "y": cols["my_Nm"][k], "z": 0.0}}, log_time=t, publish_time=t)
        for i in range(1, n + 1):
            for s in SIDES:
                if hub_topic(i, s) not in log.topics:
                    continue
                hub = log.topic(hub_topic(i, s))
                c = {f: hub.fields[f].tolist() for f in hub.fields}
                base = f"/daq/trolley{i}/wheel_{ROS_SIDE[s]}"
                for k, t in enumerate(hub.t_ns.tolist()):
                    header = {"stamp": _stamp(t), "frame_id": base}
                    w.write_message(base + "/wrench", wrench, {"header": header, "wrench": {
                        "force": {"x": c["fx_N"][k], "y": c["fy_N"][k], "z": c["fz_N"][k]},
                        "torque": {"x": c["mx_Nm"][k], "y": c["my_Nm"][k], "z": c["mz_Nm"][k]}}},
                        log_time=t, publish_time=t)
                    w.write_message(base + "/accel", accel, {"header": header, "accel": {
                        "linear": {"x": 0.0, "y": 0.0, "z": c["az_mps2"][k]},
                        "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}}, log_time=t, publish_time=t)
            tr = log.topic(tie_rod_topic(i))
            d, fr = (tr.fields["displacement_m"] * 1e3).tolist(), tr.fields["force_N"].tolist()
            for k, t in enumerate(tr.t_ns.tolist()):
                w.write_message(f"/daq/trolley{i}/tie_rod", array, {"layout": layout, "data": [d[k], fr[k]]},
                                log_time=t, publish_time=t)
        strokes = [log.topic(suspension_topic(i, s)) for i in range(1, n + 1) for s in SIDES]
        matrix = np.column_stack([x.fields["stroke_m"] * 1e3 for x in strokes])
        for k, t in enumerate(strokes[0].t_ns.tolist()):
            w.write_message("/daq/suspension", array, {"layout": layout, "data": matrix[k].tolist()},
                            log_time=t, publish_time=t)
        w.finish()
    return ROS2_MAP + _strokes_map(list(range(1, n + 1)))


PROTOBUF_MAP = """\
# A vendor's protobuf DAQ: its own field names, forces in kN, the shaft in degrees and rpm,
# a time stamp in microseconds, trolleys numbered from 0, z down
format_version = 1
name = "vendor-protobuf"

[trolleys]
0 = 1
1 = 2
2 = 3
3 = 4

[sides]
inner = "left"
outer = "right"

[[channel]]
topic = "vendor/t{i}/{side}/hub"
to = "/trolley/{i}/hub/{side}"
time = "t_us"
time_unit = "us"
[channel.fields]
fx_N = { path = "force.Fx", unit = "kN" }
fy_N = { path = "force.Fy", unit = "kN" }
fz_N = { path = "force.Fz", unit = "kN", sign = -1 }
mx_Nm = { path = "moment.Mx", unit = "kN*m" }
my_Nm = { path = "moment.My", unit = "kN*m" }
mz_Nm = { path = "moment.Mz", unit = "kN*m" }
az_mps2 = { path = "acc_z", unit = "g0", sign = -1 }

[[channel]]
topic = "vendor/shaft"
to = "/shaft/state"
time = "t_us"
time_unit = "us"
[channel.fields]
angle_rad = { path = "angle_deg", unit = "deg" }
speed_radps = { path = "speed_rpm", unit = "rpm" }
torque_Nm = { path = "torque_kNm", unit = "kN*m" }
mx_Nm = { path = "bearing[0]", unit = "kN*m" }
my_Nm = { path = "bearing[1]", unit = "kN*m" }

[[channel]]
topic = "vendor/setpoint"
to = "/control/setpoint"
time = "t_us"
time_unit = "us"
fields = { speed_mps = { path = "speed_kmh", unit = "km/h" }, sideslip_rad = { path = "slip_deg", unit = "deg" }, load_N = { path = "load_kN", unit = "kN" } }

[[channel]]
topic = "vendor/t{i}/tie_rod"
to = "/trolley/{i}/tie_rod"
time = "t_us"
time_unit = "us"
fields = { displacement_m = { path = "x_mm", unit = "mm" }, force_N = { path = "f_kN", unit = "kN" } }

[[channel]]
topic = "vendor/t{i}/{side}/stroke"
to = "/trolley/{i}/suspension/{side}"
time = "t_us"
time_unit = "us"
fields = { stroke_m = { path = "s_mm", unit = "mm" } }
"""

_VENDOR_SIDE = {"left": "inner", "right": "outer"}


def _vendor_classes():
    """The vendor's message classes, built from a descriptor as its .proto would give."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    D = descriptor_pb2.FieldDescriptorProto
    fdp = descriptor_pb2.FileDescriptorProto(name="vendor/daq.proto", package="vendor.daq", syntax="proto3")

    def message(name, fields):
        m = fdp.message_type.add(name=name)
        for k, (fname, ftype, label, type_name) in enumerate(fields, start=1):
            f = m.field.add(name=fname, number=k, type=ftype, label=label or D.LABEL_OPTIONAL)
            if type_name:
                f.type_name = type_name

    dbl, i64, msg, rep = D.TYPE_DOUBLE, D.TYPE_INT64, D.TYPE_MESSAGE, D.LABEL_REPEATED
    message("Force", [("Fx", dbl, 0, ""), ("Fy", dbl, 0, ""), ("Fz", dbl, 0, "")])
    message("Moment", [("Mx", dbl, 0, ""), ("My", dbl, 0, ""), ("Mz", dbl, 0, "")])
    message("Hub", [("t_us", i64, 0, ""), ("force", msg, 0, ".vendor.daq.Force"),
                    ("moment", msg, 0, ".vendor.daq.Moment"), ("acc_z", dbl, 0, "")])
    message("Shaft", [("t_us", i64, 0, ""), ("angle_deg", dbl, 0, ""), ("speed_rpm", dbl, 0, ""),
                      ("torque_kNm", dbl, 0, ""), ("bearing", dbl, rep, "")])
    message("Setpoint", [("t_us", i64, 0, ""), ("speed_kmh", dbl, 0, ""), ("slip_deg", dbl, 0, ""),
                         ("load_kN", dbl, 0, "")])
    message("TieRod", [("t_us", i64, 0, ""), ("x_mm", dbl, 0, ""), ("f_kN", dbl, 0, "")])
    message("Stroke", [("t_us", i64, 0, ""), ("s_mm", dbl, 0, "")])
    pool = descriptor_pool.DescriptorPool()
    fd = pool.Add(fdp)
    return {name: message_factory.GetMessageClass(fd.message_types_by_name[name])
            for name in ("Hub", "Shaft", "Setpoint", "TieRod", "Stroke")}


def write_protobuf(log: RunLog, path: str | Path) -> str:
    """``log``'s DAQ topics as a vendor's protobuf MCAP file (its own names and units, time
    stamps in us: the log's times must be whole microseconds); returns its channel map."""
    import math

    from mcap_protobuf.writer import Writer

    from aptlab.units import G_MPS2, KMH

    cls = _vendor_classes()
    n = max(int(name.split("/")[2]) for name in log.topics if name.startswith("/trolley/"))
    rad_per_rpm = 2.0 * math.pi / 60.0
    with open(path, "wb") as f:
        w = Writer(f)
        sp = log.topic(SETPOINT)
        for k, t in enumerate(sp.t_ns.tolist()):
            w.write_message("vendor/setpoint", cls["Setpoint"](
                t_us=t // 1000, speed_kmh=float(sp.fields["speed_mps"][k]) / KMH,
                slip_deg=math.degrees(float(sp.fields["sideslip_rad"][k])),
                load_kN=float(sp.fields["load_N"][k]) / 1e3), log_time=t, publish_time=t)
        sh = log.topic(SHAFT_STATE)
        for k, t in enumerate(sh.t_ns.tolist()):
            c = {f: float(v[k]) for f, v in sh.fields.items()}
            w.write_message("vendor/shaft", cls["Shaft"](
                t_us=t // 1000, angle_deg=math.degrees(c["angle_rad"]), speed_rpm=c["speed_radps"] / rad_per_rpm,
                torque_kNm=c["torque_Nm"] / 1e3, bearing=[c["mx_Nm"] / 1e3, c["my_Nm"] / 1e3]),
                log_time=t, publish_time=t)
        for i in range(1, n + 1):
            for s in SIDES:
                base = f"vendor/t{i - 1}/{_VENDOR_SIDE[s]}"
                if hub_topic(i, s) in log.topics:
                    hub = log.topic(hub_topic(i, s))
                    for k, t in enumerate(hub.t_ns.tolist()):
                        c = {f: float(v[k]) for f, v in hub.fields.items()}
                        w.write_message(base + "/hub", cls["Hub"](
                            t_us=t // 1000, force={"Fx": c["fx_N"] / 1e3, "Fy": c["fy_N"] / 1e3, "Fz": -c["fz_N"] / 1e3},
                            moment={"Mx": c["mx_Nm"] / 1e3, "My": c["my_Nm"] / 1e3, "Mz": c["mz_Nm"] / 1e3},
                            acc_z=-c["az_mps2"] / G_MPS2), log_time=t, publish_time=t)
                st = log.topic(suspension_topic(i, s))
                for k, t in enumerate(st.t_ns.tolist()):
                    w.write_message(base + "/stroke", cls["Stroke"](t_us=t // 1000, s_mm=float(st.fields["stroke_m"][k]) * 1e3),
                                    log_time=t, publish_time=t)
            tr = log.topic(tie_rod_topic(i))
            for k, t in enumerate(tr.t_ns.tolist()):
                w.write_message(f"vendor/t{i - 1}/tie_rod", cls["TieRod"](
                    t_us=t // 1000, x_mm=float(tr.fields["displacement_m"][k]) * 1e3,
                    f_kN=float(tr.fields["force_N"][k]) / 1e3), log_time=t, publish_time=t)
        w.finish()
    return PROTOBUF_MAP
