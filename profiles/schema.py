"""What a printer or material profile must say, as data: section -> key -> (type, low, high).

``low``/``high`` bound numbers (inclusive) and the length of lists; ``None`` means unbounded.
A key whose type is ``list[str]`` holds G-code lines; ``POINTS`` is a polygon of [x, y] points in
millimetres. Optional keys have a default as a 4th item: keys added after the first profiles were
written are optional, so existing files stay valid.
"""

POINTS = list[tuple[float, float]]

PRINTER = {
    "printer": {
        "name": (str, 1, 64),
        "display_name": (str, 1, 80),
        # another printer profile this one starts from; its own tables override the parent's keys
        "inherits": (str, 0, 64, ""),
    },
    "machine": {
        "width_mm": (float, 10, 2000),
        "depth_mm": (float, 10, 2000),
        "height_mm": (float, 10, 2000),
        "heated_bed": (bool, None, None),
        "nozzle_mm": (float, 0.1, 2.0),
        "nozzle_options_mm": (list[float], 1, 16),
        "filament_mm": (float, 1.0, 3.2),
        "origin_at_center": (bool, None, None, False),
        # Cura's gantry_height: the tallest object printable one-at-a-time under the X/Y gantry
        # (0: not given).
        "gantry_height_mm": (float, 0, 2000, 0.0),
        # Print head with fans around the nozzle (Cura's machine_head_with_fans_polygon).
        "head_polygon_mm": (POINTS, 0, 64, []),
        # Bed regions the nozzle must not print on (clips, screws), in bed-centre coordinates
        # (Cura's machine_disallowed_areas).
        "disallowed_areas_mm": (list[POINTS], 0, 32, []),
    },
    "layers": {
        "min_mm": (float, 0.01, 1.0),
        "max_mm": (float, 0.01, 2.0),
        "default_mm": (float, 0.01, 2.0),
        "first_mm": (float, 0.01, 2.0),
    },
    "limits": {
        "max_hotend_c": (float, 100, 500),
        "max_bed_c": (float, 0, 200),
        # the firmware refuses to extrude below this (PREVENT_COLD_EXTRUSION)
        "min_extrude_c": (float, 0, 400, 170.0),
    },
    "motion": {
        "max_feedrate_x_mm_s": (float, 1, 2000),
        "max_feedrate_y_mm_s": (float, 1, 2000),
        "max_feedrate_z_mm_s": (float, 0.1, 500),
        "max_feedrate_e_mm_s": (float, 0.1, 500),
        "acceleration_mm_s2": (float, 10, 100000),
        "jerk_xy_mm_s": (float, 0, 100),
        "jerk_z_mm_s": (float, 0, 100),
        "jerk_e_mm_s": (float, 0, 100),
        # firmware per-axis limits and resolution, X, Y, Z, E (empty: not given)
        "max_acceleration_mm_s2": (list[float], 0, 4, []),
        "steps_per_mm": (list[float], 0, 4, []),
    },
    "speeds": {
        "print_mm_s": (float, 1, 1000),
        "wall_outer_mm_s": (float, 1, 1000),
        "wall_inner_mm_s": (float, 1, 1000),
        "skin_mm_s": (float, 1, 1000),
        "infill_mm_s": (float, 1, 1000),
        "first_layer_mm_s": (float, 1, 1000),
        "travel_mm_s": (float, 1, 2000),
        "z_mm_s": (float, 0.1, 500),
    },
    "retraction": {
        "length_mm": (float, 0, 20),
        "speed_mm_s": (float, 1, 200),
        "min_travel_mm": (float, 0, 100),
        "z_hop_mm": (float, 0, 10),
        "firmware": (bool, None, None),
    },
    "link": {
        "baud": (int, 1200, 4000000),
        "rx_buffer_bytes": (int, 16, 65536),
        "command_slots": (int, 1, 256),
        "dialect": (str, ["um2", "marlin2", "prusa"]),
        "max_command_bytes": (int, 16, 1024, 96),  # MAX_CMD_SIZE: longer lines are cut
        "planner_blocks": (int, 1, 256, 16),  # BLOCK_BUFFER_SIZE
        "min_segment_time_s": (float, 0, 1, 0.02),  # the firmware slows moves shorter than this
    },
    "gcode": {
        "usb_flavor": (str, ["marlin"]),
        "sd_flavor": (str, ["ultigcode", "marlin"]),
        "start_usb": (list[str], 0, 200),
        "end_usb": (list[str], 0, 200),
    },
}

MATERIAL = {
    "material": {
        "name": (str, 1, 64),
        "display_name": (str, 1, 80),
        "inherits": (str, 0, 64, ""),
        "hotend_c": (float, 150, 400),
        "bed_c": (float, 0, 150),
        "first_layer_hotend_c": (float, 150, 400),
        "first_layer_bed_c": (float, 0, 150),
        "density_g_cm3": (float, 0.5, 3.0),
        "fan_percent": (float, 0, 100),
        "min_layer_time_s": (float, 0, 120),
        "flow_percent": (float, 50, 150, 100.0),
    },
}
