import "./style.css";
import { startApp } from "./app";

const mount = document.getElementById("app");
if (mount) startApp(mount);
