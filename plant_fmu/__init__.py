"""The nonlinear motor–gear–arm plant: the physics, written once, and its FMU.

Runtime modules here import only the standard library, because they are bundled
into the FMUs and run inside whatever Python the host provides.
"""
