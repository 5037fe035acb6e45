"""Sensors: the RGB-D head camera, contact logging and the microphone (contact audio)."""

#: The microphone's sample rate (Hz), the rate of FAILURE's mono 16-bit WAVs; the synthesizer,
#: the envs' per-step audio blocks, the episode record and the dataset layout all use it.
SAMPLE_RATE = 16000
