"""A simulated five-room office (the layout of KTH-IDOL2) for runs with no recordings at hand.

`write_run(out, lighting, camera_height, seed, frames)` renders a robot's drive through the corridor,
printer area, kitchen, one- and two-person offices into images plus a `places.lst`; `Simulation`
gives the frames in memory. It is a simulation: vectorised ray casting of boxes, cylinders and
spheres with procedural textures, baked lamp and sky light with shadows, per-pixel sun, and a camera
with auto-exposure, blur and noise. See README, section "Simulated office".
"""
from place_recognition.simulation.building import PLACES
from place_recognition.simulation.lighting import LIGHTINGS
from place_recognition.simulation.run import SimFrame, Simulation, SimulationError, check_request, visit_list, write_run

__all__ = ['LIGHTINGS', 'PLACES', 'SimFrame', 'Simulation', 'SimulationError', 'check_request', 'visit_list',
           'write_run']
