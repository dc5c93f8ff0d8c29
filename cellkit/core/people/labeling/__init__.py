"""Zone labelling by a team of annotators: the zones and their plan, handing out frames, who labelled
what, and how well they agree."""
