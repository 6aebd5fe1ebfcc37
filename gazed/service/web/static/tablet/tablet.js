var key = "{{key}}";
var shown = "";
function poll() {
  var r = new XMLHttpRequest();
  r.open("GET", "/" + key + "/state", true);
  r.onreadystatechange = function () {
    if (r.readyState !== 4) { return; }
    if (r.status === 200) {
      var state = JSON.parse(r.responseText);
      var want = state.url ? state.url : "about:blank";
      if (want !== shown) {
        document.getElementById("page").src = want;
        shown = want;
      }
    }
    setTimeout(poll, 250);
  };
  r.send();
}
poll();
