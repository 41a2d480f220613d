"""The pure numpy core: no ``bpy`` or ``gpu`` import anywhere below this package."""
