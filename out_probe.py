import bpy
s = bpy.context.scene
c = s.cycles
p = c.bl_rna.properties['denoiser']
print("PROBE items", [(i.identifier, i.value) for i in p.enum_items])
print("PROBE default", repr(p.default), "raw get", c.get('denoiser'))
print("PROBE keys", list(c.keys())[:50])
import _cycles; print("PROBE oidn", _cycles.with_openimagedenoise)
# which enums in cycles warn
for q in c.bl_rna.properties:
    if q.type == 'ENUM' and not q.is_enum_flag:
        vals = [i.value for i in q.enum_items]
        raw = c.get(q.identifier)
        print("PROBE enum", q.identifier, raw, vals[:6], len(vals))
