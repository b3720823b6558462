"""rosbag2 bags (metadata v8, MCAP) without rosbag2: writing, reading, repair, trimming, offline validation.

Pure (no rclpy). Modules: ``typestore`` (Jazzy types + cbha_msgs), ``writer`` (BagWriter), ``mcap_file``
(ChunkedMcapWriter, the MCAP file under BagWriter), ``reader``
(open_bag, bag_info, check_bag, load_run), ``errors`` (BagError and kin), ``metadata`` (metadata.yaml v8),
``repair`` (repair_bag), ``trim`` (trim_bag),
``validate`` (validate_bag -> ValidationReport), ``plots`` (Figs. 6-8 and more), ``synthetic``
(suite-rate test bags). See docs/bags.md.
"""

__all__ = [
    "errors", "mcap_file", "metadata", "plots", "reader", "repair", "synthetic", "trim", "typestore",
    "validate", "writer",
]
