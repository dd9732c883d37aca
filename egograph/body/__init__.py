"""The body model: Pinocchio kinematics, shape, mass properties and geometry."""
