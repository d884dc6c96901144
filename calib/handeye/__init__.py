"""Hand/eye (book chapter 8, A X = X B), base and tool together (chapter 10, A X = Y B), base from points
(chapter 9). Frames and the two setups: `calib.handeye._data`; conventions: README "Conventions"."""
