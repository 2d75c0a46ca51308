"""Converters: an exported dataset as the folders public amodal, pose and segmentation code
reads (``convert_targets``; COCO polygons ``convert``, BOP ``bop``, YOLO ``yolo``), and the
hash manifest a conversion leaves (``convert_manifest``).

May import: ``base`` to ``checks``.
"""
