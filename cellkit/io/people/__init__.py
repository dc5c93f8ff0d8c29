"""Files and databases of the people half: keypoint files, people sessions, pose inference, models, zones and the label store."""
