"""Dense geometry enhancement: a dense depth, normal and confidence map per keyframe, aligned to the tracker's
sparse patch depths."""
