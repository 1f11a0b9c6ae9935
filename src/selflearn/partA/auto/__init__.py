"""``selflearn auto``: characterise an unknown env, look its cell up, race candidates, train the winner."""
