"""Run control: what a resumed render keeps and redoes (``resume``), and Blender's console
noise kept out of the terminal (``quiet``).

The last stage: may import every other stage.
"""
