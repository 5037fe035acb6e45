"""Contact audio: what a microphone on the robot's lower torso hears, synthesized from physics logs.

The public API of the microphone, gathered from the modules that implement it:

* :mod:`fino_sim.sensors.materials`: the material table (``assets/materials.json``);
* :mod:`fino_sim.sensors.dsp`: causal filters, noise, the room response, ``to_int16``;
* :mod:`fino_sim.sensors.synth`: the sound sources (impacts, sliding, beads, robot, background)
  and :class:`AudioConfig`;
* :mod:`fino_sim.sensors.stream`: :class:`AudioStream` (block by block, 7 ms behind the physics
  clock) and :func:`synthesize` (one stream advanced once).

Levels are dBFS re full scale 1.0 (= int16 32767, as ``to_int16`` writes); what the defaults
produce, and how to reproduce the figures, is in ``docs/audio_calibration.md``. FINO-Net's front
end reads ``to_int16(audio).astype(np.float32)`` without normalization, so these absolute levels
set its first MFCC.
"""
from .dsp import to_int16
from .robot_sound import RobotSoundLog
from .stream import AudioStream, synthesize
from .synth import AudioConfig

__all__ = ["AudioConfig", "AudioStream", "RobotSoundLog", "synthesize", "to_int16"]
