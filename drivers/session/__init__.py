"""The session file format: one ROS 2-profile MCAP file per capture (a recorded session is the replay backend).

`messages` holds the topic names and CDR schemas, `writer` writes sessions, `reader` reads them, and
`recover` salvages what a crash or a damaged disk left.
"""
