"""The Tello driver: the SDK 1.3/2.0 UDP protocol, spoken identically to a real Tello and to the simulator.

Pure parts: ``protocol`` (replies, command formatting), ``state.parse_state``, ``video.H264Reassembler``.
Edges (sockets, threads): ``commands.CommandChannel``, ``rc.RcSender``, ``state.StateReceiver``,
``video.VideoReceiver``, composed by ``link.Tello``.
"""
