
const view = Bokeh.index.find_one(source);
if (view == null || source.direction === 0) { return; }
if (source.direction > 0) { view.play_animation(); } else { view.reverse_animation(); }
