"""The ground floor: scenario parameters, kinematics, corridor geometry, the observation encoder, the
vectorised simulator and the scripted controllers.  Imports nothing above itself."""
