"""drillsim_ros: real-time torsional drill-string simulator (ROS 2 Jazzy, Python).

Physics follows Ritto et al., "Hysteretic bit/rock interaction model to analyze the torsional
dynamics of a drill string" (model in ``drillsim_ros.model``). Executables: see ``__main__``.
"""

__version__ = "0.1.0"
