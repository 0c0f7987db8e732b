"""The built-in control laws, one module each (the lines of rt_ctrl.plugins.CONTROL_LAWS)."""
