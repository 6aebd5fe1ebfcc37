function gazedPress() {
  var box = document.getElementById("gazed-button");
  box.style.visibility = "hidden";
  var r = new XMLHttpRequest();
  r.open("POST", "/{{key}}/button", true);
  r.setRequestHeader("Content-Type", "application/x-www-form-urlencoded");
  // A press that got no answer (the network, or the server failed) comes back, to be
  // pressed again; one that was answered, counted or refused for good, stays gone.
  r.onreadystatechange = function () {
    if (r.readyState === 4 && (r.status === 0 || r.status >= 500)) {
      box.style.visibility = "visible";
    }
  };
  r.send("page={{page}}");
}
