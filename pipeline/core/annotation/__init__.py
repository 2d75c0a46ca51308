"""Masks and annotations: COCO RLE (``rle``), the occlusion rule (``occlusion``), mask algebra
(``masks``) and the annotation records (``annotations``).

May import: ``base``, ``camera``, ``config``, ``scene``, ``sensors``.
"""
