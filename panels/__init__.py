"""N-panel UI of the FIRE3D extension (View3D > Sidebar > FIRE3D)."""

from . import main_panel

modules = (main_panel,)


def register():
    for module in modules:
        module.register()


def unregister():
    for module in reversed(modules):
        module.unregister()
