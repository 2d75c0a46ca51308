"""Scene planning, as plain data for the Blender layer to build: the object library
(``assets``, ``user_meshes``, ``hull``), a mesh's own look (``looks``), printed labels and
where they go (``labels``, ``unwrap``), materials (``materials``), shading normals
(``shading``), random scenes (``sampling``), the per-image plan (``plan``) and the
settled objects' contact depths (``contacts``).

May import: ``base``, ``camera``, ``config``.
"""
